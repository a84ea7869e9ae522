"""Generate the ResNet parity fixtures under tests/fixtures/resnet/.

Run from the repository root:  .venv/bin/python tools/parity/resnet.py

The networks are torchvision's own `ResNet`, `Bottleneck` and `BasicBlock`
(narrowed by a `_make_layer` override that divides every stage's `planes` by
8; the stem stays 7x7/64 + bn + maxpool), with every parameter and buffer
randomised so batch norm is non-trivial, in eval mode. The one-shot
recognition scenario ports os_tog's inference-time preprocessing and
matching (valerija-h/os_tog, os_tog/framework.py) with PIL + torchvision.
Seeded; one thread; deterministic. Files written:

  bottleneck.json             config: Bottleneck, layers [2,1,1,1], widths
                              [8,16,32,64], width_per_group 32, 5 classes
  bottleneck.safetensors      its state_dict (float32, num_batches_tracked int64)
  bottleneck.pth              torch.save(state_dict), torchvision names
  bottleneck_os_tog.pth       the same without fc.*, named as os_tog saves its
                              recognition model: module.feature_extractor.model.
                              {0,1,4,5,6,7}.* (DataParallel(TripletModel(
                              FeatureExtractor)), children()[:-1] Sequential)
  bottleneck_io.safetensors   input_i, c2_i..c5_i (layer1..layer4, NCHW),
                              pooled_i (B, C5), logits_i for 3 input shapes
  basic.json, basic.safetensors, basic_io.safetensors
                              the same for BasicBlock, layers [1,2,1,1], 3 classes
  resnet{18,34,50,101}_shapes.json
                              {name: shape} of torchvision.models.resnetXX()
  nnet/scene.png, nnet/masks.safetensors (masks uint8 (3,240,320))
  nnet/ref_{0,1}.png, nnet/ref_{0,1}_mask.png (mode L, 0/255)
  nnet/scene_input_{0,1,2}.png, nnet/ref_input_{0,1}.png
                              the 8-bit 256x256 images os_tog hands to ToTensor
                              (masked crop padded / masked reference resized);
                              the network inputs are Normalize(ToTensor(png))
  nnet/expected.safetensors   boxes, pads, embeddings, distances, choice,
                              classifier logits / probabilities
  nnet/preprocess.json        the os_tog preprocessing facts this follows
"""
import json
import os
import time

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F
import torchvision
import torchvision.transforms as T
from PIL import Image
from safetensors.torch import save_file
from torchvision.models.resnet import BasicBlock, Bottleneck, ResNet

OUT = "tests/fixtures/resnet"
SEED = 20260316
NORM_MEAN = (0.485, 0.456, 0.406)  # os_tog/config.py OSTOGConfig.NORM_MEAN
NORM_STD = (0.229, 0.224, 0.225)  # os_tog/config.py OSTOGConfig.NORM_STD
WIDTHS = [8, 16, 32, 64]


class NarrowResNet(ResNet):
    """torchvision's ResNet with every stage's `planes` divided by 8."""

    def _make_layer(self, block, planes, blocks, stride=1, dilate=False):
        return super()._make_layer(block, planes // 8, blocks, stride, dilate)


def build(block, layers, width_per_group, num_classes):
    """Random weights: torchvision's conv init (kaiming normal, fan_out), random BN affine and running
    statistics, nn.Linear's default init for fc with a random bias. |C5| stays O(1) (mean ~2, max ~40 for
    the bottleneck net); shrinking the convs makes the BN shifts dominate and the outputs input-insensitive."""
    model = NarrowResNet(block, layers, num_classes=num_classes, width_per_group=width_per_group)
    model.fc = nn.Linear(WIDTHS[-1] * block.expansion, num_classes)
    with torch.no_grad():
        for mod in model.modules():
            if isinstance(mod, nn.BatchNorm2d):
                mod.weight.uniform_(0.5, 1.5)
                mod.bias.normal_(0.0, 0.2)
                mod.running_mean.normal_(0.0, 0.2)
                mod.running_var.uniform_(0.5, 2.0)
        model.fc.bias.normal_(0.0, 0.2)
    return model.eval()


def state_dict(model):
    return {k: v.detach().clone().contiguous() for k, v in model.state_dict().items()}


def forward_all(model, x):
    """(c2, c3, c4, c5, pooled, logits) with torchvision's own modules."""
    with torch.no_grad():
        y = model.maxpool(model.relu(model.bn1(model.conv1(x))))
        c2 = model.layer1(y)
        c3 = model.layer2(c2)
        c4 = model.layer3(c3)
        c5 = model.layer4(c4)
        pooled = torch.flatten(model.avgpool(c5), 1)
        logits = model.fc(pooled)
        assert torch.equal(logits, model(x))
    return c2, c3, c4, c5, pooled, logits


def write_net(name, block, layers, width_per_group, num_classes, shapes, gen, os_tog=False):
    model = build(block, layers, width_per_group, num_classes)
    cfg = {"block": "bottleneck" if block is Bottleneck else "basic", "layers": layers, "widths": WIDTHS,
           "width_per_group": width_per_group, "stem_width": 64, "num_classes": num_classes}
    with open(os.path.join(OUT, f"{name}.json"), "w") as f:
        f.write(json.dumps(cfg) + "\n")
    sd = state_dict(model)
    save_file(sd, os.path.join(OUT, f"{name}.safetensors"))
    if os_tog:
        torch.save(sd, os.path.join(OUT, f"{name}.pth"))
        # os_tog/model.py: build_object_recognition_model = nn.DataParallel(TripletModel(FeatureExtractor()));
        # FeatureExtractor.model = nn.Sequential(*list(resnet.children())[:-1]); save_model saves
        # model.state_dict(), so keys are module.feature_extractor.model.<child index>.*
        children = [n for n, _ in model.named_children()]
        index = {n: i for i, n in enumerate(children[:-1])}
        renamed = {}
        for k, v in sd.items():
            head, rest = k.split(".", 1)
            if head == "fc":
                continue
            renamed[f"module.feature_extractor.model.{index[head]}.{rest}"] = v
        torch.save(renamed, os.path.join(OUT, f"{name}_os_tog.pth"))
    io = {}
    for i, shape in enumerate(shapes):
        x = torch.randn(*shape, generator=gen)
        outs = forward_all(model, x)
        io[f"input_{i}"] = x
        for key, t in zip(["c2", "c3", "c4", "c5", "pooled", "logits"], outs):
            io[f"{key}_{i}"] = t.contiguous()
        c5 = outs[3]
        print(f"{name} input {tuple(shape)}: |c5| mean {c5.abs().mean():.3f} max {c5.abs().max():.3f}, "
              f"logits {outs[5].flatten()[:5].tolist()}")
        assert 0.05 < c5.abs().mean() < 10 and c5.abs().max() < 100, "activations out of range"
    save_file(io, os.path.join(OUT, f"{name}_io.safetensors"))
    return model


def write_shapes():
    for arch in ["resnet18", "resnet34", "resnet50", "resnet101"]:
        with torch.device("meta"):
            m = getattr(torchvision.models, arch)(weights=None)
        shapes = {k: list(v.shape) for k, v in m.state_dict().items()}
        with open(os.path.join(OUT, f"{arch}_shapes.json"), "w") as f:
            json.dump(shapes, f, indent=0)
            f.write("\n")


# ---------------------------------------------------------------- os_tog port


def apply_mask(image, mask):
    """os_tog/framework.py apply_mask: image * mask (mask (1,H,W)), np.uint8 (truncation), PIL."""
    mask = np.repeat(mask[0][:, :, None], 3, axis=-1)
    np_img = image * mask
    return Image.fromarray(np.uint8(np_img))


def pad_amounts(w, h, ds=256):
    """os_tog/framework.py pad_PIL_image's (l, t, r, b)."""
    l, r = (ds - w) // 2, (ds - w) // 2
    t, b = (ds - h) // 2, (ds - h) // 2
    if (ds - w) % 2 != 0:
        l, r = (ds - w) // 2 + 1, (ds - w) // 2
    if (ds - h) % 2 != 0:
        t, b = (ds - h) // 2 + 1, (ds - h) // 2
    return l, t, r, b


def pad_PIL_image(image, ds=256):
    return T.Pad(pad_amounts(*image.size, ds))(image)


class FeatureExtractor(nn.Module):
    """os_tog/model.py FeatureExtractor.forward on our narrow ResNet."""

    def __init__(self, resnet):
        super().__init__()
        self.model = nn.Sequential(*list(resnet.children())[:-1])

    def forward(self, x):
        x = self.model(x)
        x = x.view(x.size(0), -1)
        return F.normalize(x, p=2)


def smooth_noise(rng, h, w, cells):
    """Bilinearly upsampled random grid, (h, w) in [0, 1]."""
    g = rng.random((cells + 1, cells + 1))
    ys = np.linspace(0, cells, h)
    xs = np.linspace(0, cells, w)
    y0 = np.minimum(ys.astype(int), cells - 1)
    x0 = np.minimum(xs.astype(int), cells - 1)
    fy = (ys - y0)[:, None]
    fx = (xs - x0)[None, :]
    a = g[y0][:, x0]
    b = g[y0][:, x0 + 1]
    c = g[y0 + 1][:, x0]
    d = g[y0 + 1][:, x0 + 1]
    return (a * (1 - fx) + b * fx) * (1 - fy) + (c * (1 - fx) + d * fx) * fy


def background(rng, h, w):
    y, x = np.mgrid[0:h, 0:w]
    base = np.stack([120 + 60 * smooth_noise(rng, h, w, 6), 110 + 50 * smooth_noise(rng, h, w, 5),
                     90 + 40 * smooth_noise(rng, h, w, 4)], -1)
    base += 12 * np.sin(x / 7.0 + y / 11.0)[:, :, None]  # wood-like grain
    base += np.round(smooth_noise(rng, h, w, 40) * 8)[:, :, None]  # fine grain (smooth: small PNGs)
    return np.clip(base, 0, 255)


def paint(img, mask, colour, rng, stripes=None):
    y, x = np.mgrid[0:img.shape[0], 0:img.shape[1]]
    col = np.array(colour, float)[None, None, :] * (0.85 + 0.3 * smooth_noise(rng, img.shape[0], img.shape[1], 8))[:, :, None]
    if stripes is not None:
        col = col * (1 - 0.35 * (np.sin(x / stripes[0] + y / stripes[1]) > 0.3))[:, :, None]
    col += rng.normal(0, 3, img.shape)
    img[mask] = np.clip(col[mask], 0, 255)


def shapes_scene(rng):
    h, w = 240, 320
    y, x = np.mgrid[0:h, 0:w]
    img = background(rng, h, w)
    # 0: a long red handle-like bar, 281 px wide (> 256: negative, odd padding -> torchvision crops)
    bar = (x >= 19) & (x < 300) & (np.abs(y - 48 - 0.06 * (x - 160)) < 9 + 6 * (x > 230))
    # 1: a green disc with a notch, 73 px
    disc = ((x - 95) ** 2 + (y - 160) ** 2 < 36.5 ** 2) & ~((x > 105) & (np.abs(y - 160) < 6))
    # 2: a small blue triangle, 13 x 11
    tri = (y >= 150) & (y < 161) & (np.abs(x - 240) <= (y - 150) * 0.6 + 0.5)
    paint(img, bar, (200, 40, 35), rng, stripes=(3.0, 50.0))
    paint(img, disc, (40, 170, 60), rng, stripes=(6.0, 6.0))
    paint(img, tri, (30, 60, 210), rng)
    masks = np.stack([bar, disc, tri]).astype(np.uint8)
    assert masks.sum(0).max() == 1
    return Image.fromarray(np.uint8(img)), masks


def reference(rng, w, h, kind):
    y, x = np.mgrid[0:h, 0:w]
    img = background(rng, h, w) * 0.8 + 40
    if kind == "disc":
        cx, cy, r = w * 0.52, h * 0.48, min(w, h) * 0.38
        m = ((x - cx) ** 2 + (y - cy) ** 2 < r ** 2) & ~((x > cx + r * 0.25) & (np.abs(y - cy) < r * 0.16))
        paint(img, m, (45, 160, 70), rng, stripes=(6.0, 6.0))
    else:  # bar, seen diagonally in a tall image
        m = np.abs((y - h * 0.5) - 1.1 * (x - w * 0.5)) < 14
        m &= (np.abs(x - w * 0.5) < w * 0.42)
        paint(img, m, (190, 45, 40), rng, stripes=(3.0, 50.0))
    return Image.fromarray(np.uint8(np.clip(img, 0, 255))), Image.fromarray((m * 255).astype(np.uint8), mode="L")


def mask_box(m):
    ys, xs = np.nonzero(m)
    return [int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1]


def write_nnet(model):
    out = os.path.join(OUT, "nnet")
    os.makedirs(out, exist_ok=True)
    rng = np.random.default_rng(SEED + 7)
    scene, masks = shapes_scene(rng)
    scene.save(os.path.join(out, "scene.png"))
    save_file({"masks": torch.from_numpy(masks)}, os.path.join(out, "masks.safetensors"))
    refs = []
    for r, (w, h, kind) in enumerate([(200, 160, "disc"), (180, 220, "bar")]):
        im, mk = reference(rng, w, h, kind)
        im.save(os.path.join(out, f"ref_{r}.png"))
        mk.save(os.path.join(out, f"ref_{r}_mask.png"))
        refs.append((f"ref_{r}.png", f"ref_{r}_mask.png"))

    embedder = FeatureExtractor(model).eval()
    normalize_transform = T.Normalize(NORM_MEAN, NORM_STD)
    tensor_transform = T.ToTensor()

    # OS_TOG.load_reference_image + get_reference_feature (re-read from the PNGs, as os_tog does)
    ref_pixels, ref_inputs, ref_feats = [], [], []
    for img_path, mask_path in refs:
        ref_img = Image.open(os.path.join(out, img_path))
        mask = np.array(Image.open(os.path.join(out, mask_path)))
        ref_img = apply_mask(ref_img, (mask[np.newaxis, :, :] / 255.0))
        ref_img_resized = T.Resize((256, 256))(ref_img)
        ref_pixels.append(np.array(ref_img_resized))
        processed = normalize_transform(tensor_transform(ref_img_resized))[None, :, :, :]
        ref_inputs.append(processed[0])
        with torch.no_grad():
            ref_feats.append(embedder(processed).cpu().detach().numpy())  # [1, C] float32

    # OS_TOG.get_object_features: pred_boxes are the detector's float xyxy, truncated with astype(np.int32);
    # here the masks' own tight boxes (exclusive end) stand in for them.
    rgb_image = np.array(Image.open(os.path.join(out, "scene.png")))
    boxes = np.array([mask_box(m) for m in masks], np.float32)
    pred_mask = masks.astype(np.int32)[:, None]  # (N, 1, H, W) like (masks > 0.5).astype(np.int32)
    c = model.fc.in_features
    pred_feats = np.zeros((len(boxes), c))  # float64, as os_tog's np.zeros((N, 2048))
    pred_idxs = np.zeros((len(boxes)))
    scene_pixels, scene_inputs, pads = [], [], []
    for pred_idx, bbox in enumerate(boxes):
        x1, y1, x2, y2 = bbox.astype(np.int32)
        object_mask = apply_mask(rgb_image, pred_mask[pred_idx])
        object_crop = object_mask.crop((x1, y1, x2, y2))
        pads.append(pad_amounts(*object_crop.size))
        object_padded = pad_PIL_image(object_crop)
        assert object_padded.size == (256, 256)
        scene_pixels.append(np.array(object_padded))
        processed = normalize_transform(tensor_transform(object_padded))[None, :, :, :]
        scene_inputs.append(processed[0])
        with torch.no_grad():
            pred_feats[pred_idx] = embedder(processed).cpu().detach().numpy()
        pred_idxs[pred_idx] = pred_idx

    # OS_TOG.find_nearest_obj_idx, once per reference
    dist = np.zeros((len(ref_feats), len(boxes)))
    chosen = []
    for r, ref_feature in enumerate(ref_feats):
        rep = np.tile(ref_feature, (len(pred_feats), 1))
        d = np.sqrt(np.sum(np.power((rep - pred_feats), 2), 1))
        dist[r] = d
        st = np.stack((pred_idxs, d), axis=-1)
        srt = np.array(sorted(st, key=lambda v: v[1]))
        chosen.append(int(srt[:, 0][0].astype(np.int32)))

    # the classifier recognizer: the full model (with fc) on the same scene inputs
    with torch.no_grad():
        logits = torch.cat([model(x[None]) for x in scene_inputs])
    probs = torch.softmax(logits, dim=1)

    # the stored 8-bit images reproduce the inputs exactly
    px = torch.from_numpy(np.stack(scene_pixels)).permute(0, 3, 1, 2).float().div(255)
    mean, std = torch.tensor(NORM_MEAN).view(1, 3, 1, 1), torch.tensor(NORM_STD).view(1, 3, 1, 1)
    assert torch.equal(px.sub(mean).div(std), torch.stack(scene_inputs))
    # batched embedding agrees with os_tog's one-at-a-time loop
    with torch.no_grad():
        assert torch.allclose(embedder(torch.stack(scene_inputs)).double(), torch.from_numpy(pred_feats), atol=1e-6)

    expected = {
        "boxes": torch.from_numpy(boxes.astype(np.int64)),
        "pads": torch.tensor(pads, dtype=torch.int64),
        "scene_emb": torch.from_numpy(pred_feats.astype(np.float32)),
        "ref_emb": torch.from_numpy(np.concatenate(ref_feats)),
        "dist": torch.from_numpy(dist.astype(np.float32)),
        "chosen": torch.tensor(chosen, dtype=torch.int64),
        "scene_logits": logits.contiguous(),
        "scene_probs": probs.contiguous(),
    }
    save_file(expected, os.path.join(out, "expected.safetensors"))
    for s, px in enumerate(scene_pixels):
        Image.fromarray(px).save(os.path.join(out, f"scene_input_{s}.png"))
    for r, px in enumerate(ref_pixels):
        Image.fromarray(px).save(os.path.join(out, f"ref_input_{r}.png"))
    with open(os.path.join(out, "preprocess.json"), "w") as f:
        json.dump(PREPROCESS, f, indent=1)
        f.write("\n")
    print("nnet boxes", boxes.astype(int).tolist(), "pads", pads)
    print("nnet dist", dist.round(4).tolist(), "chosen", chosen)
    print("nnet probs", probs.numpy().round(3).tolist())


PREPROCESS = {
    "source": "github valerija-h/os_tog, commit d54695e, os_tog/framework.py (class OS_TOG and module helpers), "
              "os_tog/model.py, os_tog/config.py",
    "normalisation": "torchvision ToTensor() (uint8 HWC -> float CHW / 255) then Normalize(NORM_MEAN, NORM_STD) with "
                     "OSTOGConfig.NORM_MEAN = (0.485, 0.456, 0.406), NORM_STD = (0.229, 0.224, 0.225); batch of one",
    "reference": [
        "OS_TOG.load_reference_image: ref_img = Image.open(img_path) (RGB PNG); mask = np.array(Image.open(mask_path)) "
        "(8-bit 0/255); ref_img = apply_mask(ref_img, mask[np.newaxis] / 255.0)",
        "OS_TOG.get_reference_feature: Resize((256, 256)) of the WHOLE masked reference image (no crop to the mask's "
        "box, no padding, aspect ratio not kept), default interpolation BILINEAR on a PIL image, i.e. "
        "PIL Image.resize((256, 256), BILINEAR) (PIL's resize is always antialiased: the filter support scales with "
        "the downscale factor; torchvision's antialias flag does not apply to PIL inputs); result stays 8-bit RGB",
        "then ToTensor, Normalize, [None] -> object_model -> feature [1, C] (float32 numpy)",
    ],
    "scene_objects": [
        "OS_TOG.get_object_features, per predicted object, in this order: mask, crop, pad (no resize)",
        "boxes are Mask R-CNN pred_boxes (float x1, y1, x2, y2), converted with bbox.astype(np.int32): truncation "
        "toward zero (floor for the non-negative boxes), not rounding; not recomputed from the mask",
        "apply_mask(rgb_image, pred_mask[i]) with pred_mask[i] (1, H, W) int32 of (masks > 0.5): image * mask, "
        "np.uint8, Image.fromarray (the whole image is masked first)",
        "object_mask.crop((x1, y1, x2, y2)): PIL crop, right/bottom exclusive, so the crop is (x2 - x1) x (y2 - y1)",
        "pad_PIL_image(crop, ds=256): l = r = (ds - w) // 2, t = b = (ds - h) // 2 (Python floor division); if "
        "(ds - w) % 2 != 0 then l = (ds - w) // 2 + 1 (odd remainder goes to the left), likewise t gets the extra "
        "row (top); then torchvision.transforms.Pad((l, t, r, b)) (fill 0, constant)",
        "box wider/taller than 256: the same formula gives negative amounts (e.g. w = 281: l = -12, r = -13) and "
        "torchvision's PIL pad crops those many columns/rows instead (a centre crop to 256, the odd extra pixel "
        "removed on the right/bottom); no resize, object pixels outside are lost",
        "then ToTensor, Normalize, [None] -> object_model; features stored in np.zeros((N, 2048)) (float64)",
    ],
    "embedder": "os_tog/model.py FeatureExtractor: nn.Sequential(*list(resnet50.children())[:-1]) (conv1, bn1, "
                "relu, maxpool, layer1..4, avgpool; fc dropped), x.view(B, -1), F.normalize(x, p=2) (dim 1, eps "
                "1e-12); OS_TOG.load_models uses object_model.module.feature_extractor in eval()",
    "matching": "OS_TOG.find_nearest_obj_idx: Euclidean distance sqrt(sum((ref - feat)^2)) in float64 numpy between "
                "the reference feature (tiled) and every scene object feature; sorted ascending with Python's "
                "stable sort, the first index is chosen (ties: lowest object index); no threshold",
    "checkpoint": "os_tog/model.py build_object_recognition_model = nn.DataParallel(TripletModel(FeatureExtractor())); "
                  "save_model saves model.state_dict(): keys module.feature_extractor.model.{0: conv1, 1: bn1, "
                  "4: layer1, 5: layer2, 6: layer3, 7: layer4}.*; no fc; TripletModel.skip (guided embeddings) is "
                  "an Identity with no parameters",
    "this_fixture": "scene boxes are the masks' tight boxes [xmin, ymin, xmax + 1, ymax + 1] (what astype(np.int32) "
                    "of a tight detector box gives); scene_input_<s>.png / ref_input_<r>.png are the 8-bit padded / "
                    "resized images instead of the float inputs, which are exactly (pixels / 255 - mean) / std in "
                    "float32, ToTensor then Normalize (checked by the generator)",
}


def main():
    torch.set_num_threads(1)
    torch.manual_seed(SEED)
    t0 = time.time()
    os.makedirs(OUT, exist_ok=True)
    gen = torch.Generator().manual_seed(SEED + 1)
    bottleneck = write_net("bottleneck", Bottleneck, [2, 1, 1, 1], 32, 5,
                           [(1, 3, 64, 64), (2, 3, 57, 71), (1, 3, 97, 83)], gen, os_tog=True)
    write_net("basic", BasicBlock, [1, 2, 1, 1], 64, 3, [(1, 3, 64, 64), (1, 3, 45, 61)], gen)
    write_shapes()
    write_nnet(bottleneck)
    print(f"done in {time.time() - t0:.1f}s")


if __name__ == "__main__":
    main()
