"""Generate the CLIP parity fixtures under tests/fixtures/clip/.

Run from the repository root:  .venv/bin/python tools/parity/clip.py

Everything is built with the reference implementations (transformers' CLIPModel
and CLIPTokenizer, PIL + torchvision's OpenAI transform) and seeded, so the
output is deterministic. Files written:

  tokenizer/tokenizer.json   the real CLIP BPE vocabulary (from open_clip's
                             bpe_simple_vocab_16e6.txt.gz) in the hub's format
  tokenizer/cases.json       >= 200 strings and transformers' ids (77 max)
  tiny/config.json, tiny/model.safetensors, tiny/tokenizer.json
                             a 2-layer random CLIPModel and a small CLIP-style
                             tokenizer (the first merges of the real vocabulary)
  tiny/io.safetensors        inputs and expected outputs of the tiny model
  preprocess/*.png, preprocess/expected.safetensors
                             photo-like images and the OpenAI transform's
                             uint8 224x224 crops
  recognizer/*               a scene, masks, boxes and the expected zero-shot scores
"""
import os
import sys

# tools/parity/kernels.py would shadow the `kernels` package transformers imports.
sys.path = [p for p in sys.path if os.path.abspath(p or ".") != os.path.dirname(os.path.abspath(__file__))]

import gzip
import json
import os
import string

import numpy as np
import open_clip
import torch
import torchvision.transforms as T
from PIL import Image
from safetensors.torch import save_file
from transformers import CLIPConfig, CLIPModel, CLIPTokenizer

OUT = "tests/fixtures/clip"
SEED = 5


def bytes_to_unicode():
    bs = list(range(ord("!"), ord("~") + 1)) + list(range(ord("¡"), ord("¬") + 1)) + list(range(ord("®"), ord("ÿ") + 1))
    cs = bs[:]
    n = 0
    for b in range(256):
        if b not in bs:
            bs.append(b)
            cs.append(256 + n)
            n += 1
    return [chr(c) for c in cs]


def clip_vocab(n_merges):
    """vocab and merges as OpenAI's SimpleTokenizer builds them, with the first n_merges merges."""
    path = os.path.join(os.path.dirname(open_clip.__file__), "bpe_simple_vocab_16e6.txt.gz")
    lines = gzip.open(path).read().decode("utf-8").split("\n")
    merges = [tuple(m.split()) for m in lines[1 : 49152 - 256 - 2 + 1]][:n_merges]
    units = bytes_to_unicode()
    vocab = units + [u + "</w>" for u in units] + ["".join(m) for m in merges]
    vocab += ["<|startoftext|>", "<|endoftext|>"]
    return {t: i for i, t in enumerate(vocab)}, merges


def build_tokenizer(n_merges, out_dir):
    vocab, merges = clip_vocab(n_merges)
    tok = CLIPTokenizer(vocab=vocab, merges=merges)
    os.makedirs(out_dir, exist_ok=True)
    tok.backend_tokenizer.save(os.path.join(out_dir, "tokenizer.json"), pretty=False)
    return tok


def tokenizer_cases():
    objects = ["mug", "hammer", "scissors", "spatula", "knife", "screwdriver", "pan", "bottle", "cup", "brush",
               "wrench", "toothbrush", "ladle", "kettle", "teapot", "pliers", "saw", "spoon", "fork", "umbrella"]
    styles = ["a {}", "A {}", "the {}", "a photo of a {}", "A RED {}", "blue {} with a handle", "{}.", "{}!",
              "a {}, please", "an old {} (metal)", "{} #2", "the 3rd {}", "small-{}", "{}'s handle",
              "it's a {}", "we're holding the {}"]
    cases = [s.format(o) for o in objects for s in styles[:8]]
    cases += [s.format(o) for o in objects[:8] for s in styles[8:]]
    cases += [
        "", " ", "a", "A", "12345", "3.14159", "1,000,000 mugs", "100% cotton", "e-mail me@example.com",
        "C++ & Rust", "hello   world", "tab\there", "new\nline", "  leading and trailing  ",
        "café", "naïve résumé", "Ångström", "straße", "日本語のテキスト", "中文 杯子", "한국어", "Привет мир",
        "emoji 🙂 mug ☕", "ﬁne ligature", "e\u0301 combining", "the mug's handle isn't red", "they'll've done",
        "I'M SHOUTING", "MiXeD CaSe HaMmEr", "<|startoftext|>", "<|endoftext|> after", "a <|endoftext|> b",
        "quotes \"double\" and 'single'", "brackets [x] {y} (z)", "math 2+2=4, 3*3=9", "under_score", "slash/path\\back",
        "...", "?!?!", "--", "$9.99", "#hashtag @user", "x" * 100,
    ]
    # TD-TOG-style descriptions D_o (the paper quotes "round thin paintbrush with wooden handle and light bristles")
    cases += [
        "round thin paintbrush with wooden handle and light bristles",
        "Round thin paintbrush with wooden handle and light bristles.",
        "digital thermometer with a white body and grey tip",
        "paint roller with a blue handle and a white fluffy roller",
        "pizza cutter with a black plastic handle and a steel wheel",
        "orange bottle of vitamins with a white lid",
        "Vitamin C bottle (1000mg), yellow label",
        "small silver screw with a flat head, 3cm long",
        "long Phillips-head screw; zinc-plated",
        "red-handled scissors with pointed blades",
        "vegetable peeler with a green rubber grip",
        "a 12\" adjustable wrench",
    ]
    long = " ".join(f"word{i}" for i in range(60))
    cases += [long, "a " * 90, " ".join(string.ascii_lowercase) * 4, "pneumonoultramicroscopicsilicovolcanoconiosis " * 12]
    return cases


def gen_tokenizer():
    tok = build_tokenizer(49152 - 256 - 2, os.path.join(OUT, "tokenizer"))
    cases = tokenizer_cases()
    ids = [tok(c, truncation=True, max_length=77)["input_ids"] for c in cases]
    with open(os.path.join(OUT, "tokenizer", "cases.json"), "w") as f:
        json.dump({"max_length": 77, "cases": [{"text": c, "ids": i} for c, i in zip(cases, ids)]}, f, ensure_ascii=False)
    print("tokenizer cases:", len(cases), "truncated:", sum(len(i) == 77 for i in ids))


def randomise(model, gen):
    with torch.no_grad():
        for name, p in model.named_parameters():
            if name == "logit_scale":
                continue
            if "norm" in name and name.endswith("weight"):
                p.copy_(1.0 + 0.1 * torch.randn(p.shape, generator=gen))
            elif name.endswith("bias"):
                p.copy_(0.1 * torch.randn(p.shape, generator=gen))
            else:
                p.copy_(0.2 * torch.randn(p.shape, generator=gen))


def openai_transform(size):
    return T.Compose([T.Resize(size, interpolation=T.InterpolationMode.BICUBIC), T.CenterCrop(size),
                      lambda im: im.convert("RGB"), T.ToTensor(),
                      T.Normalize((0.48145466, 0.4578275, 0.40821073), (0.26862954, 0.26130258, 0.27577711))])


def gen_tiny():
    out = os.path.join(OUT, "tiny")
    tok = build_tokenizer(200, out)
    vocab_size = len(tok.get_vocab())
    cfg = CLIPConfig(
        text_config=dict(vocab_size=vocab_size, hidden_size=32, intermediate_size=64, num_hidden_layers=2,
                         num_attention_heads=4, max_position_embeddings=77, hidden_act="quick_gelu",
                         bos_token_id=tok.bos_token_id, eos_token_id=tok.eos_token_id, pad_token_id=tok.pad_token_id,
                         projection_dim=24),
        vision_config=dict(hidden_size=48, intermediate_size=96, num_hidden_layers=2, num_attention_heads=4,
                           image_size=32, patch_size=8, hidden_act="quick_gelu", projection_dim=24),
        projection_dim=24,
    )
    torch.manual_seed(SEED)
    model = CLIPModel(cfg).eval()
    gen = torch.Generator().manual_seed(SEED)
    randomise(model, gen)
    model.save_pretrained(out)
    texts = ["a red mug", "A HAMMER with a long wooden handle!", "the spatula's blade, 2nd from left"]
    enc = tok(texts, padding="max_length", truncation=True, max_length=77, return_tensors="pt")
    pixel_values = torch.randn((3, 3, 32, 32), generator=gen)
    with torch.no_grad():
        img = model.get_image_features(pixel_values=pixel_values)
        txt = model.get_text_features(input_ids=enc["input_ids"])
        img = getattr(img, "pooler_output", img)
        txt = getattr(txt, "pooler_output", txt)
        o = model(input_ids=enc["input_ids"], pixel_values=pixel_values)
        vision_pooled = model.vision_model(pixel_values=pixel_values).pooler_output
        text_pooled = model.text_model(input_ids=enc["input_ids"]).pooler_output
    tensors = {"pixel_values": pixel_values, "input_ids": enc["input_ids"].to(torch.int64),
               "image_embeds": img, "text_embeds": txt, "logits_per_image": o.logits_per_image,
               "vision_pooled": vision_pooled, "text_pooled": text_pooled}
    save_file({k: v.contiguous() for k, v in tensors.items()}, os.path.join(out, "io.safetensors"))
    with open(os.path.join(out, "texts.json"), "w") as f:
        json.dump(texts, f)
    return model, tok


def photo_like(rng, w, h):
    """A smooth, textured, photo-like RGB image: gradients, blobs, edges and noise."""
    y, x = np.mgrid[0:h, 0:w].astype(np.float32)
    img = np.zeros((h, w, 3), np.float32)
    for c in range(3):
        a, b, p = rng.uniform(-1, 1, 3)
        img[..., c] = 128 + 60 * np.sin(a * x / 17 + b * y / 23 + p)
    for _ in range(6):
        cx, cy, r = rng.uniform(0, w), rng.uniform(0, h), rng.uniform(5, min(w, h) / 3)
        col = rng.uniform(0, 255, 3)
        m = ((x - cx) ** 2 + (y - cy) ** 2) < r * r
        img[m] = 0.3 * img[m] + 0.7 * col
    img[:, int(w * 0.6):int(w * 0.6) + 3] = 250
    img += rng.normal(0, 6, img.shape)
    return Image.fromarray(np.clip(img, 0, 255).astype(np.uint8))


def gen_preprocess():
    out = os.path.join(OUT, "preprocess")
    os.makedirs(out, exist_ok=True)
    rng = np.random.default_rng(SEED)
    sizes = [(300, 225), (181, 257), (150, 110), (224, 224)]
    resize_crop = T.Compose([T.Resize(224, interpolation=T.InterpolationMode.BICUBIC), T.CenterCrop(224)])
    expected = {}
    for i, (w, h) in enumerate(sizes):
        im = photo_like(rng, w, h)
        im.save(os.path.join(out, f"photo{i}.png"))
        expected[f"photo{i}"] = torch.from_numpy(np.array(resize_crop(im)))
    save_file(expected, os.path.join(out, "expected.safetensors"))


def pad_pil_image(image, ds=256):
    """os_tog's pad_PIL_image: zero padding to ds x ds, odd remainder on the left/top."""
    w, h = image.size
    l, r = (ds - w) // 2, (ds - w) // 2
    t, b = (ds - h) // 2, (ds - h) // 2
    if (ds - w) % 2 != 0:
        l = (ds - w) // 2 + 1
    if (ds - h) % 2 != 0:
        t = (ds - h) // 2 + 1
    return T.Pad((l, t, r, b))(image)


def gen_recognizer(model, tok):
    out = os.path.join(OUT, "recognizer")
    os.makedirs(out, exist_ok=True)
    rng = np.random.default_rng(SEED + 1)
    scene = photo_like(rng, 160, 120)
    scene.save(os.path.join(out, "scene.png"))
    h, w = 120, 160
    y, x = np.mgrid[0:h, 0:w]
    masks = np.stack([((x - 40) ** 2 + (y - 50) ** 2 < 30 ** 2), (x > 90) & (x < 151) & (y > 10) & (y < 71),
                      ((x - 100) ** 2 / 900 + (y - 95) ** 2 / 200 < 1)]).astype(np.uint8)
    boxes = []
    for m in masks:
        ys, xs = np.nonzero(m)
        boxes.append([float(xs.min()), float(ys.min()), float(xs.max() + 1), float(ys.max() + 1)])
    transform = openai_transform(32)
    crops = []
    for m, bx in zip(masks, boxes):
        x1, y1, x2, y2 = np.array(bx).astype(np.int32)
        masked = Image.fromarray(np.uint8(np.array(scene) * np.repeat(m[:, :, None], 3, axis=-1)))
        crops.append(transform(pad_pil_image(masked.crop((x1, y1, x2, y2)))))
    description = "a red mug"
    enc = tok([description], padding="max_length", truncation=True, max_length=77, return_tensors="pt")
    with torch.no_grad():
        img = model.get_image_features(pixel_values=torch.stack(crops))
        txt = model.get_text_features(input_ids=enc["input_ids"])
        img = getattr(img, "pooler_output", img)
        txt = getattr(txt, "pooler_output", txt)
    img = img / img.norm(dim=-1, keepdim=True)
    txt = txt / txt.norm(dim=-1, keepdim=True)
    scores = (100.0 * img @ txt.T).squeeze(1).softmax(dim=0)
    save_file({"masks": torch.from_numpy(masks), "boxes": torch.tensor(boxes, dtype=torch.float32),
               "pixel_values": torch.stack(crops), "scores": scores.float()}, os.path.join(out, "expected.safetensors"))
    with open(os.path.join(out, "description.txt"), "w") as f:
        f.write(description)
    print("recognizer scores", scores.tolist())


if __name__ == "__main__":
    gen_tokenizer()
    model, tok = gen_tiny()
    gen_preprocess()
    gen_recognizer(model, tok)
