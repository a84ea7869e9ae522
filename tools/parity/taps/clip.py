"""clip: transformers' CLIPModel and CLIPTokenizer, OpenAI preprocessing (PIL + torchvision).

Runs transformers' `CLIPModel` with the given weights (safetensors or a `.pth`
state dict in transformers' key names) on the prompts (`--text`, tokenized by
transformers' `CLIPTokenizer`, padded to the longest with `<|endoftext|>`,
truncated to 77) and the images (OpenAI's transform: Resize(S, bicubic) +
CenterCrop(S) + ToTensor + Normalize, S the model's image size), and writes

  text.input_ids, text.embeddings, text.layers.<i>, text.last_hidden_state,
  text.pooled, text.embeds (projection, not normalized),
  image.pixel_values, image.embeddings, image.pre_layrnorm, image.layers.<i>,
  image.pooled, image.embeds (projection, not normalized), logits_per_image.

The prompts are stored as a JSON list of strings in the metadata (`texts`):
`tog parity clip` tokenizes them itself (with `tokenizer.json` beside the
weights) and compares its ids with `text.input_ids`.
"""

import json
import os
import sys

from . import common
from .common import noise_floors, read_images, write_reference
from .common import load_state_dict as common_load_state_dict

DEFAULT_TEXTS = ["a photo of a mug", "a hammer with a long wooden handle", "the spatula's blade"]
MEAN = (0.48145466, 0.4578275, 0.40821073)
STD = (0.26862954, 0.26130258, 0.27577711)


def _import_transformers():
    # tools/parity/kernels.py (on sys.path through reference_taps.py) would
    # shadow the `kernels` package transformers imports.
    here = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    saved = list(sys.path)
    sys.path[:] = [p for p in sys.path if os.path.abspath(p or ".") != here]
    mod = sys.modules.get("kernels")
    if mod is not None and os.path.abspath(getattr(mod, "__file__", "") or "").startswith(here):
        del sys.modules["kernels"]
    try:
        import transformers  # noqa: F401
        from transformers import CLIPConfig, CLIPModel, CLIPTokenizer
    finally:
        sys.path[:] = saved
    return CLIPConfig, CLIPModel, CLIPTokenizer


def add_arguments(p):
    p.add_argument("--text", nargs="+", default=None,
                   help=f"prompts for the text tower (default: {DEFAULT_TEXTS})")
    p.add_argument("--config", default=None,
                   help="transformers config.json (default: config.json beside the weights, else ViT-B/32)")
    p.add_argument("--tokenizer", default=None,
                   help="tokenizer.json (default: tokenizer.json beside the weights)")


def load_state_dict(paths):
    return common_load_state_dict(paths)


def vit_b32_config():
    """openai/clip-vit-base-patch32's hyper-parameters (tog's `ClipConfig::vit_base_patch32`)."""
    return {
        "projection_dim": 512,
        "text_config": dict(vocab_size=49408, hidden_size=512, intermediate_size=2048, num_hidden_layers=12,
                            num_attention_heads=8, max_position_embeddings=77, layer_norm_eps=1e-5,
                            hidden_act="quick_gelu", bos_token_id=0, eos_token_id=2, pad_token_id=1),
        "vision_config": dict(hidden_size=768, intermediate_size=3072, num_hidden_layers=12, num_attention_heads=12,
                              image_size=224, patch_size=32, num_channels=3, layer_norm_eps=1e-5,
                              hidden_act="quick_gelu"),
    }


def openai_transform(size):
    import torchvision.transforms as T

    return T.Compose([T.Resize(size, interpolation=T.InterpolationMode.BICUBIC), T.CenterCrop(size),
                      lambda im: im.convert("RGB"), T.ToTensor(), T.Normalize(MEAN, STD)])


def _out(o):
    return o[0] if isinstance(o, (tuple, list)) else o


def to_tensor(tf, image, dtype=None):
    """`tf(image)`; with `dtype`, torchvision's ToTensor (which makes the
    default float dtype) and Normalize compute in `dtype`."""
    import torch

    if dtype is None:
        return tf(image)
    saved = torch.get_default_dtype()
    torch.set_default_dtype(dtype)
    try:
        return tf(image)
    finally:
        torch.set_default_dtype(saved)


def reference_taps(model, tok, texts, images, dtype=None):
    """The taps of `model` (in float32, or float64 with `dtype`
    torch.float64: the images' ToTensor + Normalize then compute in float64
    too) on `texts` and `images`, in compute order."""
    import torch
    from PIL import Image

    cfg = model.config
    taps = []
    hooks = []

    def tap(name):
        def hook(_module, _inputs, output):
            taps.append((name, _out(output).detach().clone()))
        return hook

    tm, vm = model.text_model, model.vision_model
    hooks.append(tm.embeddings.register_forward_hook(tap("text.embeddings")))
    for i, layer in enumerate(tm.encoder.layers):
        hooks.append(layer.register_forward_hook(tap(f"text.layers.{i}")))
    hooks.append(vm.embeddings.register_forward_hook(tap("image.embeddings")))
    hooks.append(vm.pre_layrnorm.register_forward_hook(tap("image.pre_layrnorm")))
    for i, layer in enumerate(vm.encoder.layers):
        hooks.append(layer.register_forward_hook(tap(f"image.layers.{i}")))

    with torch.no_grad():
        text_embeds = image_embeds = None
        if texts:
            enc = tok(texts, padding=True, truncation=True, max_length=77, return_tensors="pt")
            ids = enc["input_ids"].to(torch.int64)
            taps.append(("text.input_ids", ids))
            # transformers' text tower (causal mask only, as CLIPModel runs it for features)
            out = tm(input_ids=ids)
            taps.append(("text.last_hidden_state", out.last_hidden_state))
            taps.append(("text.pooled", out.pooler_output))
            text_embeds = model.text_projection(out.pooler_output)
            taps.append(("text.embeds", text_embeds))
        if images:
            size = cfg.vision_config.image_size
            tf = openai_transform(size)
            px = torch.stack([to_tensor(tf, Image.fromarray(im), dtype) for im in images])
            taps.append(("image.pixel_values", px))
            out = vm(pixel_values=px)
            taps.append(("image.pooled", out.pooler_output))
            image_embeds = model.visual_projection(out.pooler_output)
            taps.append(("image.embeds", image_embeds))
        for h in hooks:
            h.remove()
        if texts and images:
            o = model(input_ids=ids, pixel_values=px)
            taps.append(("logits_per_image", o.logits_per_image))
    # The hooks fire in compute order within each tower; put the inputs first.
    order = (["text.input_ids", "text.embeddings"] + [f"text.layers.{i}" for i in range(len(tm.encoder.layers))]
             + ["text.last_hidden_state", "text.pooled", "text.embeds", "image.pixel_values", "image.embeddings",
                "image.pre_layrnorm"] + [f"image.layers.{i}" for i in range(len(vm.encoder.layers))]
             + ["image.pooled", "image.embeds", "logits_per_image"])
    by_name = dict(taps)
    taps = [(n, by_name[n]) for n in order if n in by_name]
    return taps


def run(args):
    import torch

    CLIPConfig, CLIPModel, CLIPTokenizer = _import_transformers()
    here = os.path.dirname(os.path.abspath(args.weights[0]))
    cfg_path = args.config or os.path.join(here, "config.json")
    if os.path.isfile(cfg_path):
        with open(cfg_path) as f:
            cfg_dict = json.load(f)
    elif args.config:
        raise SystemExit(f"config {args.config} not found")
    else:
        print("no config.json beside the weights: using ViT-B/32's hyper-parameters", file=sys.stderr)
        cfg_dict = vit_b32_config()
    cfg = CLIPConfig(**cfg_dict)
    model = CLIPModel(cfg).eval()
    sd = load_state_dict(args.weights)
    missing, unexpected = model.load_state_dict(sd, strict=False)
    missing = [k for k in missing if not k.endswith("position_ids")]
    if missing:
        raise SystemExit(f"the weights lack {len(missing)} tensors of CLIPModel, e.g. {missing[:5]}")
    if unexpected:
        print(f"ignored {len(unexpected)} tensors not in CLIPModel, e.g. {unexpected[:5]}", file=sys.stderr)

    tok_path = args.tokenizer or os.path.join(here, "tokenizer.json")
    if not os.path.isfile(tok_path):
        raise SystemExit(f"no tokenizer {tok_path}: give --tokenizer tokenizer.json (the hub's)")
    tok = CLIPTokenizer(tokenizer_file=tok_path)

    texts = args.text if args.text is not None else DEFAULT_TEXTS
    images = read_images(args.image)
    if not texts and not images:
        raise SystemExit("give --text or --image (or both)")

    taps = reference_taps(model, tok, texts, images)
    floors = None
    if common.NOISE_FLOOR:
        # Every tap is dense (the token ids are the same integers): all get a floor.
        taps64 = reference_taps(model.double(), tok, texts, images, torch.float64)
        floors = noise_floors(taps, taps64)
    inputs = {}
    config = json.loads(cfg.to_json_string())
    write_reference(args.out, "clip", images, taps, inputs=inputs, config=config,
                    reference=f"transformers CLIPModel + CLIPTokenizer, OpenAI transform (torchvision), "
                              f"transformers {__import__('transformers').__version__}",
                    metadata={"texts": json.dumps(texts, ensure_ascii=False)}, floors=floors)
