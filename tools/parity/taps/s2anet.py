"""s2anet: mmrotate S²A-Net (the torch port in tools/parity/s2anet.py): backbone, FPN, FAM, AlignConv, ODM, detections.

The reference is tools/parity/s2anet.py's re-implementation of mmrotate
0.3.4's S²A-Net inference path (mmcv does not install here; see that file),
run on the user's checkpoint (mmrotate names; `.pth` as mmrotate saves it, or
safetensors) with mmrotate's test pipeline (RResize through cv2 INTER_LINEAR,
Normalize, Pad). The network's sizes are read from the checkpoint (backbone
depth and widths, FPN / head channels, classes, FAM and ODM depths); the
test-time settings are mmrotate's `s2anet_r50_fpn_1x_dota_le135` unless
`--config` gives tog's JSON configuration. `or_conv.indices` is used from the
checkpoint when it holds it (as mmcv does), else the table ORConv2d registers.

Taps, per image `image<i>.` (in the order mmrotate computes them: each stage
on all levels before the next; L = p3..p7):
  input (1,3,H,W)            the normalized, padded network input
  backbone.c2..c5            ResNet stages (NCHW)
  fpn.p3..p7                 FPN outputs
  fam.L.cls, fam.L.reg       FAM head (RotatedRetinaHead) logits and deltas
  fam.L.rois (HW,5)          FAM boxes decoded against the anchors (refine_bboxes)
  align.L                    AlignConv output
  odm.L.or_feat, odm.L.pooled   ORConv2d output, RotationInvariantPooling of it
  odm.L.cls, odm.L.reg       ODM logits and deltas
  dets.boxes (n,5), dets.scores (n), dets.labels (n)   after rotated NMS

Unless --no-noise-floor, the reference runs a second time in float64 (the
network converted, the f32 network input converted) and stores each tap's
max |f32 − f64| as `floor.<tap>`. The FAM rois' f64 angles are taken modulo
π to the f32 ones first (an angle at the edge of the le135 range may wrap in
one run only). The detections are a set ordered by score (their f64 rows need
not be the f32 rows): each f32 detection is paired one to one with an f64
detection of the same label, largest rotated IoU first (pair_detections);
when the counts are equal and every f32 detection has a partner with IoU ≥
0.9, dets.boxes (the f64 angles taken modulo π to the partner's) and
dets.scores get floors over the paired rows; otherwise they get none and a
note on stderr says why. dets.labels never has one (labels are exact).
"""

import json
import os
import re
import sys

import numpy as np
import torch

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import s2anet as ref  # noqa: E402  (tools/parity/s2anet.py)
from taps import common  # noqa: E402
from taps.common import noise_floors, read_images, write_reference  # noqa: E402
from taps.common import load_state_dict as common_load_state_dict


def add_arguments(p):
    p.add_argument("--config", help="tog's S2ANetConfig JSON (default: sizes from the checkpoint, "
                                    "mmrotate's s2anet_r50_fpn_1x_dota_le135 test settings)")


def load_state_dict(paths):
    # mmcv checkpoints pickle a `meta` dict beside the state dict
    return common_load_state_dict(paths, weights_only=False)


def depth(sd, prefix):
    idx = {int(m.group(1)) for k in sd for m in [re.match(re.escape(prefix) + r"\.(\d+)\.", k)] if m}
    return max(idx) + 1 if idx else 0


def config_from_checkpoint(sd):
    """tog's S2ANetConfig of the network the checkpoint holds, with mmrotate's test settings."""
    layers = [depth(sd, f"backbone.layer{s}") for s in range(1, 5)]
    if "backbone.layer1.0.conv3.weight" not in sd:
        raise SystemExit("reference_taps.py s2anet: the backbone is not a Bottleneck ResNet (no backbone.layer1.0.conv3)")
    widths = [int(sd[f"backbone.layer{s}.0.conv1.weight"].shape[0]) for s in range(1, 5)]
    c = ref.full_config()
    c["backbone"].update({"layers": layers, "widths": widths,
                          "stem_width": int(sd["backbone.conv1.weight"].shape[0])})
    c.update({
        "fpn_channels": int(sd["neck.fpn_convs.0.conv.weight"].shape[0]),
        "feat_channels": int(sd["fam_head.reg_convs.0.conv.weight"].shape[0]),
        "num_classes": int(sd["odm_head.odm_cls.weight"].shape[0]),
    })
    c.pop("stacked_convs", None)
    c["fam_stacked_convs"] = depth(sd, "fam_head.reg_convs")
    c["odm_stacked_convs"] = depth(sd, "odm_head.reg_convs")
    return c


def normalise_depths(c):
    """tog's reading of the head depths: `stacked_convs` sets both unless the specific keys say otherwise."""
    c = dict(c)
    both = c.pop("stacked_convs", 2)
    c.setdefault("fam_stacked_convs", both)
    c.setdefault("odm_stacked_convs", both)
    return c


def build(cfg, sd):
    model = ref.S2ANet(cfg)
    feat, nc = cfg["feat_channels"], cfg["num_classes"]
    # tools/parity/s2anet.py builds both heads 2 deep; rebuild them at the configured depths.
    model.fam_head = ref.FamHead(cfg["fpn_channels"], feat, nc, stacked=cfg["fam_stacked_convs"])
    model.odm_head = ref.OdmHead(feat, nc, stacked=cfg["odm_stacked_convs"])
    missing, unexpected = model.load_state_dict(sd, strict=False)
    missing = [k for k in missing if not (k.endswith("num_batches_tracked") or k == "odm_head.or_conv.indices")]
    if missing or unexpected:
        raise SystemExit(f"reference_taps.py s2anet: checkpoint does not fit the network: "
                         f"missing {missing[:10]}, unexpected {unexpected[:10]}")
    return model.eval()


def image_taps(model, cfg, rgb, dtype=torch.float32):
    """(taps) of one image, in compute order; `dtype`: the network input's
    (the model must be in it too), float64 for the noise floor."""
    rec = {"c": [], "fpn": None, "fam": [], "or": [], "pooled": []}
    hooks = []
    for s in range(1, 5):
        hooks.append(getattr(model.backbone, f"layer{s}").register_forward_hook(
            lambda _m, _i, o: rec["c"].append(o)))
    hooks.append(model.neck.register_forward_hook(lambda _m, _i, o: rec.__setitem__("fpn", o)))
    hooks.append(model.fam_head.register_forward_hook(lambda _m, _i, o: rec["fam"].append(o)))
    hooks.append(model.odm_head.or_conv.register_forward_hook(lambda _m, _i, o: rec["or"].append(o)))
    hooks.append(model.odm_head.cls_convs[0].register_forward_pre_hook(
        lambda _m, i: rec["pooled"].append(i[0])))
    try:
        _resized, x, img_shape, sf = ref.prepare(rgb, cfg["test_scale"], cfg["pad_divisor"])
        x = x.to(dtype)
        with torch.no_grad():
            levels = model.forward_levels(x)
            dets, scores, labels = model.get_bboxes(levels, img_shape, sf)
    finally:
        for h in hooks:
            h.remove()
    n = len(levels)
    assert len(rec["c"]) == 4 and len(rec["fam"]) == n and len(rec["or"]) == n and len(rec["pooled"]) == n
    L = [f"p{i + 3}" for i in range(n)]
    taps = [("input", x)]
    taps += [(f"backbone.c{s + 2}", c) for s, c in enumerate(rec["c"])]
    taps += [(f"fpn.{L[i]}", p) for i, p in enumerate(rec["fpn"])]
    for i, (cls, reg) in enumerate(rec["fam"]):
        taps += [(f"fam.{L[i]}.cls", cls), (f"fam.{L[i]}.reg", reg)]
    taps += [(f"fam.{L[i]}.rois", lv[0]) for i, lv in enumerate(levels)]
    taps += [(f"align.{L[i]}", lv[1]) for i, lv in enumerate(levels)]
    for i, (_rois, _aligned, cls, reg) in enumerate(levels):
        taps += [(f"odm.{L[i]}.or_feat", rec["or"][i]), (f"odm.{L[i]}.pooled", rec["pooled"][i]),
                 (f"odm.{L[i]}.cls", cls), (f"odm.{L[i]}.reg", reg)]
    taps += [("dets.boxes", dets.reshape(-1, 5)), ("dets.scores", scores.reshape(-1)),
             ("dets.labels", labels.reshape(-1).to(torch.int64))]
    return taps


def unwrapped_angles(rois64, rois32):
    """`rois64` with each angle moved by a multiple of π to the nearest of
    the f32 run's: an angle at the edge of the le135 range may wrap in one
    run and not the other, and the floor is meant to be the rounding, not π."""
    r = rois64.clone()
    a32 = rois32[:, 4].to(r.dtype)
    r[:, 4] = a32 + torch.remainder(r[:, 4] - a32 + np.pi / 2, np.pi) - np.pi / 2
    return r


PAIR_IOU = 0.9


def pair_detections(boxes32, labels32, boxes64, labels64, min_iou=PAIR_IOU):
    """One-to-one pairing of the f32 run's detections with the f64 run's:
    same label, largest rotated IoU first (greedy over all same-label pairs,
    ties by row order). Returns (perm, None) with perm[i] the f64 row of f32
    row i when the counts are equal and every f32 row has a distinct partner
    with IoU ≥ min_iou, else (None, reason)."""
    b32 = boxes32.detach().double().cpu().numpy()
    b64 = boxes64.detach().double().cpu().numpy()
    l32 = labels32.detach().cpu().numpy()
    l64 = labels64.detach().cpu().numpy()
    n32, n64 = len(b32), len(b64)
    if n32 != n64:
        return None, f"{n32} f32 detections, {n64} f64 detections"
    # rotated boxes whose centres are further apart than the sum of their
    # half-diagonals do not meet: skip them (IoU 0) before shapely
    r32 = np.hypot(b32[:, 2], b32[:, 3]) / 2
    r64 = np.hypot(b64[:, 2], b64[:, 3]) / 2
    cand = []
    for i in range(n32):
        for j in np.nonzero(l64 == l32[i])[0]:
            if np.hypot(*(b32[i, :2] - b64[j, :2])) > r32[i] + r64[j]:
                continue
            iou = ref.rotated_iou(b32[i], b64[j])
            if iou > 0:
                cand.append((-iou, i, int(j)))
    cand.sort()
    perm = [-1] * n32
    iou_of = [0.0] * n32
    used = set()
    for neg, i, j in cand:
        if perm[i] < 0 and j not in used:
            perm[i], iou_of[i] = j, -neg
            used.add(j)
    bad = [i for i in range(n32) if perm[i] < 0 or iou_of[i] < min_iou]
    if bad:
        i = bad[0]
        what = "no partner" if perm[i] < 0 else f"best distinct partner IoU {iou_of[i]:.4f}"
        return None, (f"{len(bad)} of {n32} f32 detections without a distinct same-label f64 partner "
                      f"of IoU >= {min_iou} (row {i}, label {int(l32[i])}: {what})")
    return torch.tensor(perm, dtype=torch.long), None


def paired_detections(taps, taps64, n_images):
    """taps64 with each image's f64 dets.boxes / dets.scores reordered to the
    f32 rows they pair with (boxes' angles taken modulo π to the partner's),
    and the glob patterns of the detection taps that get no floor."""
    by32, by64 = dict(taps), dict(taps64)
    replace, exclude = {}, ["image*.dets.labels"]
    for i in range(n_images):
        p = f"image{i}.dets."
        perm, why = pair_detections(by32[p + "boxes"], by32[p + "labels"], by64[p + "boxes"], by64[p + "labels"])
        if perm is None:
            print(f"image {i}: dets.boxes / dets.scores get no noise floor: {why}", file=sys.stderr)
            exclude += [p + "boxes", p + "scores"]
            continue
        replace[p + "boxes"] = unwrapped_angles(by64[p + "boxes"][perm], by32[p + "boxes"])
        replace[p + "scores"] = by64[p + "scores"][perm]
        print(f"image {i}: {len(perm)} detections paired with the float64 run's")
    return [(name, replace.get(name, v)) for name, v in taps64], exclude


def run(args):
    if not args.image:
        raise SystemExit("reference_taps.py s2anet: give at least one --image")
    sd = load_state_dict(args.weights)
    if args.config:
        with open(args.config) as f:
            cfg = normalise_depths(json.load(f))
    else:
        cfg = config_from_checkpoint(sd)
    model = build(cfg, sd)
    images = read_images(args.image)

    def all_taps(dtype):
        taps = []
        for i, rgb in enumerate(images):
            t = image_taps(model, cfg, rgb, dtype)
            n_det = int(t[-1][1].numel())
            print(f"image {i}{' (float64)' if dtype == torch.float64 else ''}: {rgb.shape[1]}x{rgb.shape[0]}, "
                  f"input {tuple(t[0][1].shape)}, {n_det} detections")
            taps += [(f"image{i}.{name}", v) for name, v in t]
        return taps

    taps = all_taps(torch.float32)
    floors = None
    if common.NOISE_FLOOR:
        model.double()
        by32 = dict(taps)
        taps64 = [(name, unwrapped_angles(v, by32[name]) if name.endswith(".rois") else v)
                  for name, v in all_taps(torch.float64)]
        # the detections are a set ordered by score: pair the rows first
        taps64, exclude = paired_detections(taps, taps64, len(images))
        floors = noise_floors(taps, taps64, exclude=exclude)
        for i in range(len(images)):
            for t in ("boxes", "scores"):
                if f"image{i}.dets.{t}" in floors:
                    print(f"image {i}: floor.dets.{t} = {floors[f'image{i}.dets.{t}']:.3g}")
    has_indices = "odm_head.or_conv.indices" in sd
    write_reference(
        args.out, "s2anet", images, taps, config=cfg,
        reference="tools/parity/s2anet.py (torch port of mmrotate 0.3.4 S2ANet + mmcv 1.7 CPU ARF/NMS; "
                  f"torch {torch.__version__}); or_conv.indices "
                  + ("from the checkpoint" if has_indices else "as ORConv2d registers it"),
        floors=floors,
    )
