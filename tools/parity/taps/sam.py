"""sam: segment-anything (SamPredictor, SamAutomaticMaskGenerator) stage by stage.

The network is Meta's `segment_anything.modeling.Sam`, built with the same
constructor calls as `build_sam.py`'s `_build_sam` (`sam_model_registry`),
from tog's SAM configuration: `--config FILE` (tog's JSON, the fields given
replacing those of the preset, as tog's `sam_config_from_json` reads it) or
`--preset vit_b|vit_l|vit_h` (default: the preset whose ViT width the
checkpoint has, e.g. vit_l for `sam_vit_l_0b3195.pth`). The checkpoint
(`.pth` as Meta ships it, or safetensors, Meta's key names) is loaded
strictly, in f32.

Per image `i` (`image<i>.` prefix), as `SamPredictor` runs it:
- preprocess: the encoder's input [1, 3, S, S] (ResizeLongestSide,
  normalise, pad: `Sam.preprocess`);
- encoder.patch_embed [1, g, g, C] (before the position embedding),
  encoder.block<k> [1, g, g, C] (the blocks chosen with --encoder-blocks),
  encoder.embedding [1, 256, g, g];
- prompt.sparse [1, T, 256], prompt.dense [1, 256, g, g] (prompt encoder on
  the stored points), prompt.dense_pe [1, 256, g, g] (`get_dense_pe`);
- decoder.low_res [3, 4g, 4g], decoder.iou [3], masks.logits [3, h, w],
  masks [3, h, w] (`predict(points, labels, multimask_output=True)`, logits
  and `> mask_threshold`);
- amg.masks [N, h, w], amg.boxes [N, 4] (XYWH), amg.predicted_iou [N],
  amg.stability_score [N], amg.points [N, 2], amg.crop_boxes [N, 4]:
  `SamAutomaticMaskGenerator(...).generate(image)` in its order.

Inputs stored: input.points [P, 2] (image pixels, f32; the reference runs
on exactly these values) and input.labels [P]. The generator's parameters
are stored with tog's network configuration, under its `amg` key.

Noise floors (unless --no-noise-floor): the predictor's taps are computed a
second time with the network in float64 (`to_float64`; the image, points and
labels as before, the points' coordinates in float64), and each stores
max |f32 − f64| as `floor.<tap>`, but for `masks` (thresholded, compared
by IoU: a floor does not apply). The generator's taps (`amg.*`) are a set
ordered by score, thresholded and filtered, whose float64 rows need not be
the float32 ones: they get no floor, and the generator runs in float32 only.
"""

import json
from functools import partial

import numpy as np
import torch

from taps import common
from taps.common import noise_floors, read_images, write_reference
from taps.common import load_state_dict as common_load_state_dict

PRESETS = {
    "vit_b": dict(embed_dim=768, depth=12, num_heads=12, global_attn_indexes=[2, 5, 8, 11]),
    "vit_l": dict(embed_dim=1024, depth=24, num_heads=16, global_attn_indexes=[5, 11, 17, 23]),
    "vit_h": dict(embed_dim=1280, depth=32, num_heads=16, global_attn_indexes=[7, 15, 23, 31]),
}


def preset_config(name):
    """tog's `SamConfig::vit_*()` as a JSON dict (build_sam.py's values)."""
    p = PRESETS[name]
    return {
        "encoder": {
            "img_size": 1024,
            "patch_size": 16,
            "in_chans": 3,
            "embed_dim": p["embed_dim"],
            "depth": p["depth"],
            "num_heads": p["num_heads"],
            "mlp_ratio": 4,
            "out_chans": 256,
            "qkv_bias": True,
            "use_rel_pos": True,
            "use_abs_pos": True,
            "window_size": 14,
            "global_attn_indexes": list(p["global_attn_indexes"]),
        },
        "prompt_embed_dim": 256,
        "mask_in_chans": 16,
        "num_multimask_outputs": 3,
        "iou_head_depth": 3,
        "iou_head_hidden_dim": 256,
        "decoder_depth": 2,
        "decoder_heads": 8,
        "decoder_mlp_dim": 2048,
        "mask_threshold": 0.0,
        "pixel_mean": [123.675, 116.28, 103.53],
        "pixel_std": [58.395, 57.12, 57.375],
    }


AMG_DEFAULTS = dict(
    points_per_side=32,
    points_per_batch=64,
    pred_iou_thresh=0.88,
    stability_score_thresh=0.95,
    stability_score_offset=1.0,
    box_nms_thresh=0.7,
    crop_n_layers=0,
    crop_nms_thresh=0.7,
    crop_overlap_ratio=512 / 1500,
    crop_n_points_downscale_factor=1,
    min_mask_region_area=0,
)


def add_arguments(p):
    p.add_argument("--preset", choices=sorted(PRESETS), default=None,
                   help="tog's SAM preset (default: the one matching the checkpoint's ViT width)")
    p.add_argument("--config", default=None,
                   help="tog's SAM JSON configuration (fields replace the preset's), e.g. "
                        "tests/fixtures/sam/tiny_sam_config.json")
    p.add_argument("--point", nargs=2, type=float, action="append", metavar=("X", "Y"), default=None,
                   help="a prompt point in image pixels (repeat for more; default: the first image's centre)")
    p.add_argument("--label", type=int, action="append", default=None,
                   help="label of each --point: 1 foreground, 0 background (default all 1)")
    p.add_argument("--encoder-blocks", default="global",
                   help="ViT blocks whose outputs are stored: all, global (the global-attention blocks, "
                        "default), none, or a comma list of indices")
    p.add_argument("--no-amg", action="store_true", help="skip the automatic mask generator")
    for k, v in AMG_DEFAULTS.items():
        p.add_argument("--amg-" + k.replace("_", "-"), dest="amg_" + k, type=type(v), default=v,
                       help=f"SamAutomaticMaskGenerator's {k} (default {v:g})")


def load_state_dict(paths):
    sd = common_load_state_dict(paths)
    if any(k.startswith("vision_encoder.") for k in sd):
        raise SystemExit("transformers-named SAM checkpoint: the reference is Meta's segment-anything; "
                         "give Meta's checkpoint (sam_vit_*.pth) with the same weights")
    return {k: v.float() if v.is_floating_point() else v for k, v in sd.items()}


def resolve_config(args, sd):
    if args.preset is not None:
        preset = args.preset
    else:
        w = sd.get("image_encoder.patch_embed.proj.weight")
        width = None if w is None else w.shape[0]
        preset = next((n for n, p in PRESETS.items() if p["embed_dim"] == width), "vit_l")
    cfg = preset_config(preset)
    if args.config:
        with open(args.config) as f:
            patch = json.load(f)
        patch.pop("amg", None)
        for k, v in patch.items():
            if k == "encoder":
                for ek, ev in v.items():
                    if ek not in cfg["encoder"]:
                        raise SystemExit(f"{args.config}: unknown encoder field {ek}")
                    cfg["encoder"][ek] = ev
            elif k in cfg:
                cfg[k] = v
            else:
                raise SystemExit(f"{args.config}: unknown field {k}")
    return cfg


def build(cfg):
    """`_build_sam` of build_sam.py, with every hyper-parameter from `cfg`."""
    from segment_anything.modeling import ImageEncoderViT, MaskDecoder, PromptEncoder, Sam, TwoWayTransformer

    e = cfg["encoder"]
    c = cfg["prompt_embed_dim"]
    g = e["img_size"] // e["patch_size"]
    sam = Sam(
        image_encoder=ImageEncoderViT(
            img_size=e["img_size"],
            patch_size=e["patch_size"],
            in_chans=e["in_chans"],
            embed_dim=e["embed_dim"],
            depth=e["depth"],
            num_heads=e["num_heads"],
            mlp_ratio=e["mlp_ratio"],
            out_chans=e["out_chans"],
            qkv_bias=e["qkv_bias"],
            norm_layer=partial(torch.nn.LayerNorm, eps=1e-6),
            use_abs_pos=e["use_abs_pos"],
            use_rel_pos=e["use_rel_pos"],
            window_size=e["window_size"],
            global_attn_indexes=tuple(e["global_attn_indexes"]),
        ),
        prompt_encoder=PromptEncoder(
            embed_dim=c,
            image_embedding_size=(g, g),
            input_image_size=(e["img_size"], e["img_size"]),
            mask_in_chans=cfg["mask_in_chans"],
        ),
        mask_decoder=MaskDecoder(
            num_multimask_outputs=cfg["num_multimask_outputs"],
            transformer=TwoWayTransformer(
                depth=cfg["decoder_depth"],
                embedding_dim=c,
                mlp_dim=cfg["decoder_mlp_dim"],
                num_heads=cfg["decoder_heads"],
            ),
            transformer_dim=c,
            iou_head_depth=cfg["iou_head_depth"],
            iou_head_hidden_dim=cfg["iou_head_hidden_dim"],
        ),
        pixel_mean=cfg["pixel_mean"],
        pixel_std=cfg["pixel_std"],
    )
    sam.mask_threshold = float(cfg["mask_threshold"])
    return sam.eval()


def block_indices(spec, cfg):
    depth = cfg["encoder"]["depth"]
    if spec == "all":
        return list(range(depth))
    if spec == "global":
        return sorted(i for i in cfg["encoder"]["global_attn_indexes"] if i < depth)
    if spec == "none":
        return []
    try:
        idx = sorted({int(s) for s in spec.split(",") if s.strip()})
    except ValueError:
        raise SystemExit(f"--encoder-blocks {spec}: not all, global, none or a comma list of indices")
    bad = [i for i in idx if not 0 <= i < depth]
    if bad:
        raise SystemExit(f"--encoder-blocks: {bad} outside 0..{depth - 1}")
    return idx


def predictor_taps(sam, img, points, labels, blocks, dtype=torch.float32):
    """The predictor's taps: `SamPredictor.predict(points, labels,
    multimask_output=True, return_logits=True)` as its body runs it
    (`apply_coords`, the coordinates as `dtype`, `predict_torch`), so that
    the float64 run keeps its coordinates in float64 (`predict` makes them
    float32)."""
    from segment_anything import SamPredictor

    got = {}
    enc = sam.image_encoder
    hooks = [
        enc.register_forward_pre_hook(lambda m, a: got.__setitem__("preprocess", a[0].clone())),
        enc.patch_embed.register_forward_hook(lambda m, a, o: got.__setitem__("encoder.patch_embed", o.clone())),
        enc.register_forward_hook(lambda m, a, o: got.__setitem__("encoder.embedding", o.clone())),
        sam.prompt_encoder.register_forward_hook(lambda m, a, o: got.__setitem__("prompt", (o[0].clone(), o[1].clone()))),
    ]
    for i in blocks:
        hooks.append(enc.blocks[i].register_forward_hook(
            lambda m, a, o, i=i: got.__setitem__(f"encoder.block{i}", o.clone())))
    try:
        pred = SamPredictor(sam)
        pred.set_image(img)
        coords = torch.as_tensor(pred.transform.apply_coords(points, pred.original_size), dtype=dtype)
        labels_t = torch.as_tensor(labels, dtype=torch.int)
        logits, iou, low = pred.predict_torch(coords[None, :, :], labels_t[None, :],
                                              multimask_output=True, return_logits=True)
        logits, iou, low = logits[0], iou[0], low[0]
    finally:
        for h in hooks:
            h.remove()
    taps = [("preprocess", got["preprocess"]), ("encoder.patch_embed", got["encoder.patch_embed"])]
    taps += [(f"encoder.block{i}", got[f"encoder.block{i}"]) for i in blocks]
    taps.append(("encoder.embedding", got["encoder.embedding"]))
    sparse, dense = got["prompt"]
    taps += [("prompt.sparse", sparse), ("prompt.dense", dense), ("prompt.dense_pe", sam.prompt_encoder.get_dense_pe())]
    taps += [
        ("decoder.low_res", low),
        ("decoder.iou", iou),
        ("masks.logits", logits),
        ("masks", logits > sam.mask_threshold),
    ]
    return taps


def amg_taps(sam, img, amg):
    from segment_anything import SamAutomaticMaskGenerator

    gen = SamAutomaticMaskGenerator(sam, output_mode="binary_mask", **amg)
    try:
        anns = gen.generate(img)
    except IndexError:
        if amg["crop_n_layers"] == 0:
            raise
        # segment-anything 1.0 fails on crop layers when no crop keeps a mask.
        print("warning: SamAutomaticMaskGenerator raised IndexError (no crop kept a mask): storing no masks")
        anns = []
    h, w = img.shape[:2]
    n = len(anns)
    masks = np.zeros((n, h, w), np.uint8)
    for k, a in enumerate(anns):
        masks[k] = a["segmentation"]
    # (shapes spelled out: with no mask kept, n = 0)
    f = lambda key, *shape: np.array([a[key] for a in anns], np.float64).reshape(n, *shape)
    return [
        ("amg.masks", masks),
        ("amg.boxes", f("bbox", 4)),
        ("amg.predicted_iou", f("predicted_iou")),
        ("amg.stability_score", f("stability_score")),
        ("amg.points", np.array([a["point_coords"][0] for a in anns], np.float64).reshape(n, 2)),
        ("amg.crop_boxes", f("crop_box", 4)),
    ]


def to_float64(sam):
    """`sam` in float64. segment-anything's random position encoding casts
    its normalised coordinates to float32 (`forward_with_coords`, and
    `forward`'s grid is float32) before multiplying them with its (now
    float64) Gaussian matrix; they are cast back to that matrix's dtype, so
    only that one rounding of coordinates in [0, 1] (relative 6e-8) stays
    float32 in the float64 run."""
    sam = sam.double()
    pe = sam.prompt_encoder.pe_layer
    encode = pe._pe_encoding
    pe._pe_encoding = lambda coords: encode(coords.to(pe.positional_encoding_gaussian_matrix.dtype))
    return sam


def reference_taps(sam, images, points, labels, blocks, amg, dtype=torch.float32):
    """Every image's taps (`image<i>.` prefix) with `sam` in `dtype`; `amg`
    None leaves out the automatic mask generator."""
    taps = []
    with torch.no_grad():
        for i, img in enumerate(images):
            per = predictor_taps(sam, img, points, labels, blocks, dtype)
            if amg is not None:
                per += amg_taps(sam, img, amg)
            taps += [(f"image{i}.{n}", v) for n, v in per]
    return taps


def run(args):
    if not args.image:
        raise SystemExit("reference_taps.py sam: give at least one --image")
    images = read_images(args.image)
    sd = load_state_dict(args.weights)
    cfg = resolve_config(args, sd)
    sam = build(cfg)
    missing, unexpected = sam.load_state_dict(sd, strict=False)
    if missing or unexpected:
        raise SystemExit(f"checkpoint does not fit the configuration: missing {missing[:8]}, unexpected {unexpected[:8]}")
    blocks = block_indices(args.encoder_blocks, cfg)
    if args.point:
        points = np.array(args.point, np.float32)
    else:
        h, w = images[0].shape[:2]
        points = np.array([[w / 2, h / 2]], np.float32)
    labels = np.array(args.label if args.label else [1] * len(points), np.int64)
    if len(labels) != len(points):
        raise SystemExit(f"{len(points)} --point but {len(labels)} --label")
    # The reference runs on the stored f32 coordinates.
    points64 = points.astype(np.float64)
    amg = None if args.no_amg else {k: getattr(args, "amg_" + k) for k in AMG_DEFAULTS}
    taps = reference_taps(sam, images, points64, labels, blocks, amg)
    floors = None
    if common.NOISE_FLOOR:
        # The generator's masks are a set ordered by score, thresholded and
        # filtered (their f64 count and order may differ): no floor, so it
        # does not run in float64. The predictor's taps are dense; its
        # thresholded `masks` are compared by IoU, which a floor does not
        # widen (one logit near the threshold would make it 1).
        taps64 = reference_taps(to_float64(sam), images, points64, labels, blocks, None, torch.float64)
        floors = noise_floors(taps, taps64, exclude=["image*.amg.*", "image*.masks"])
    stored = dict(cfg)
    if amg is not None:
        stored["amg"] = amg
    import segment_anything

    write_reference(
        args.out,
        "sam",
        images,
        taps,
        inputs={"points": points, "labels": labels},
        config=stored,
        reference=f"segment-anything {getattr(segment_anything, '__version__', '1.0')} "
                  f"SamPredictor + SamAutomaticMaskGenerator, torch {torch.__version__}",
        floors=floors,
    )
