"""maskrcnn: torchvision Mask R-CNN (maskrcnn_resnet50_fpn layout) stage by stage.

The detector is torchvision's own `MaskRCNN` (GeneralizedRCNNTransform,
BackboneWithFPN around a torchvision ResNet with FrozenBatchNorm2d as
`maskrcnn_resnet50_fpn` builds it, AnchorGenerator, RPN, RoIHeads with
MultiScaleRoIAlign, TwoMLPHead, MaskRCNNHeads, paste_masks_in_image), built
from tog's `MaskRcnnConfig` (`--config`, default `maskrcnn_resnet50_fpn` with
the checkpoint's class count) and loaded strictly from the checkpoint
(torchvision names, old or new: renamed as tog's
`KeyMap::torchvision_maskrcnn` does). It runs once per image, `model([x])`
with `x = ToTensor(img)`, and forward hooks copy every stage out of that one
call. Taps per image `i` (`image<i>.` prefix), in computing order:

  transform                 images.tensors [1, 3, Hp, Wp] (normalized, resized, padded)
  backbone.body.layer1..4   C2..C5
  backbone.fpn.0..3, pool   P2..P6
  rpn.proposals, rpn.scores filter_proposals' boxes [P, 4] (resized frame) and scores [P]
  roi_heads.box_roi_pool    [P, C, 7, 7]; roi_heads.box_head [P, R];
  roi_heads.class_logits    [P, K]; roi_heads.box_regression [P, 4K]
  roi_heads.boxes/scores/labels   postprocess_detections (resized frame)
  roi_heads.mask_roi_pool   [D, C, 14, 14]; roi_heads.mask_head [D, C', 14, 14]
  roi_heads.mask_logits     [D, 28, 28] (each detection's own class); roi_heads.mask_probs (sigmoid)
  boxes                     [D, 4] original frame
  masks.probabilities       [D, H, W] paste_masks_in_image (before thresholding)
  masks                     [D, H, W] uint8, probability > mask_threshold

and, once, `roi_align.<j>`: torchvision.ops.roi_align with non-square output
sizes on a seeded random map and boxes stored as inputs (`input.roi_align.*`;
params rows: out_h, out_w, spatial_scale, sampling_ratio, aligned).

Unless --no-noise-floor, everything runs a second time in float64 (the
network converted, the input computed in float64 from the same uint8 image,
the RoIAlign map and boxes converted) and each tap's max |f32 − f64| is
stored as `floor.<tap>`. As tog runs its heads on the reference's own
proposals and detections, so does the float64 run: its `filter_proposals`
returns the f32 run's proposals (and scores), converted, and its
`postprocess_detections` the f32 run's detections, so the floors of the box
head (box_roi_pool … box_regression), the mask head, the pasting and the
original-frame boxes are those stages' own rounding on the same rows.
rpn.proposals, rpn.scores and roi_heads.boxes/scores/labels are sets ordered
by score (in the float64 run the f32 values, given): no floor; nor `masks`
(thresholded: its tier is an IoU, which a floor does not widen).
"""

import json

import torch
import torch.nn as nn
from torchvision.models.detection import MaskRCNN
from torchvision.models.detection.anchor_utils import AnchorGenerator
from torchvision.models.detection.backbone_utils import BackboneWithFPN
from torchvision.models.detection.faster_rcnn import FastRCNNPredictor, TwoMLPHead
from torchvision.models.detection.mask_rcnn import MaskRCNNHeads, MaskRCNNPredictor
from torchvision.models.resnet import BasicBlock, Bottleneck
from torchvision.ops import roi_align
from torchvision.ops.feature_pyramid_network import LastLevelMaxPool
from torchvision.ops.misc import FrozenBatchNorm2d

from taps import common
from taps.common import noise_floors, read_images, write_reference
from taps.common import load_state_dict as common_load_state_dict
from taps.resnet import ConfigResNet, to_tensor

CLASS_TENSOR = "roi_heads.box_predictor.cls_score.weight"

# (out_h, out_w, spatial_scale, sampling_ratio, aligned)
ROI_ALIGN_CASES = [
    (7, 5, 0.5, 2, False),
    (7, 5, 0.25, 0, True),
    (3, 9, 1.0, 3, False),
]
ROI_ALIGN_ROIS = [
    [0, 1.0, 1.0, 20.0, 30.0],  # inside at scale 0.5
    [1, -10.0, -6.0, 15.0, 9.0],  # crosses the top-left border
    [0, 25.0, 18.0, 40.0, 31.0],  # crosses the bottom-right border
    [1, 7.3, 8.1, 7.9, 8.4],  # tiny
    [0, 3.0, 5.0, 3.0, 5.0],  # degenerate
    [1, 30.5, 2.25, 33.75, 24.0],  # thin and tall
    [0, -40.0, -40.0, -20.0, -20.0],  # fully outside
    [1, 0.0, 0.0, 34.0, 26.0],  # the whole map
]


def add_arguments(p):
    p.add_argument("--config", default=None,
                   help="tog's MaskRcnnConfig JSON (missing fields take maskrcnn_resnet50_fpn's values)")


def default_config(num_classes):
    """tog's MaskRcnnConfig::resnet50_fpn(num_classes)."""
    return {
        "backbone": {"block": "bottleneck", "layers": [3, 4, 6, 3], "widths": [64, 128, 256, 512],
                     "stem_width": 64, "width_per_group": 64, "num_classes": None, "bn_eps": 1e-5},
        "fpn_channels": 256,
        "representation_size": 1024,
        "mask_layers": [256, 256, 256, 256],
        "num_classes": num_classes,
        "min_size": 800,
        "max_size": 1333,
        "image_mean": [0.485, 0.456, 0.406],
        "image_std": [0.229, 0.224, 0.225],
        "rpn": {"anchor_sizes": [32.0, 64.0, 128.0, 256.0, 512.0], "aspect_ratios": [0.5, 1.0, 2.0],
                "pre_nms_top_n": 1000, "post_nms_top_n": 1000, "nms_thresh": 0.7, "score_thresh": 0.0,
                "min_size": 1e-3},
        "box_score_thresh": 0.05,
        "box_nms_thresh": 0.5,
        "detections_per_img": 100,
        "mask_threshold": 0.5,
    }


def merge(base, over):
    out = dict(base)
    for k, v in over.items():
        out[k] = merge(base[k], v) if isinstance(v, dict) and isinstance(base.get(k), dict) else v
    return out


def rename(k):
    """tog's KeyMap::torchvision_maskrcnn: strip `module.`, pre-0.13 names to today's."""
    if k.startswith("module."):
        k = k[len("module."):]
    parts = k.split(".")
    if (k.startswith("backbone.fpn.inner_blocks.") or k.startswith("backbone.fpn.layer_blocks.")) \
            and len(parts) == 5 and parts[4] in ("weight", "bias"):
        return ".".join(parts[:4] + ["0", parts[4]])
    if k in ("rpn.head.conv.weight", "rpn.head.conv.bias"):
        return "rpn.head.conv.0.0." + parts[-1]
    if k.startswith("roi_heads.mask_head.mask_fcn") and len(parts) == 4:
        n = int(parts[2][len("mask_fcn"):])
        return f"roi_heads.mask_head.{n - 1}.0.{parts[3]}"
    return k


def load_state_dict(paths):
    return {rename(k): v for k, v in common_load_state_dict(paths).items()}


def build(cfg):
    bb = cfg["backbone"]
    block = {"basic": BasicBlock, "bottleneck": Bottleneck}[bb["block"]]
    if bb.get("stem_width", 64) != 64:
        raise SystemExit("torchvision's ResNet has a 64-channel stem; backbone.stem_width must be 64")
    body = ConfigResNet(block, list(bb["layers"]), bb["widths"], width_per_group=bb["width_per_group"],
                        norm_layer=lambda c: FrozenBatchNorm2d(c, eps=bb.get("bn_eps", 1e-5)))
    del body.fc
    fpn = cfg["fpn_channels"]
    backbone = BackboneWithFPN(
        body,
        return_layers={"layer1": "0", "layer2": "1", "layer3": "2", "layer4": "3"},
        in_channels_list=[w * block.expansion for w in bb["widths"]],
        out_channels=fpn,
        extra_blocks=LastLevelMaxPool(),
    )
    r = cfg["rpn"]
    anchors = AnchorGenerator(tuple((s,) for s in r["anchor_sizes"]),
                              tuple(tuple(r["aspect_ratios"]) for _ in r["anchor_sizes"]))
    k, layers = cfg["num_classes"], cfg["mask_layers"]
    model = MaskRCNN(
        backbone,
        num_classes=None,
        min_size=cfg["min_size"],
        max_size=cfg["max_size"],
        image_mean=cfg["image_mean"],
        image_std=cfg["image_std"],
        rpn_anchor_generator=anchors,
        rpn_pre_nms_top_n_test=r["pre_nms_top_n"],
        rpn_post_nms_top_n_test=r["post_nms_top_n"],
        rpn_nms_thresh=r["nms_thresh"],
        rpn_score_thresh=r["score_thresh"],
        box_score_thresh=cfg["box_score_thresh"],
        box_nms_thresh=cfg["box_nms_thresh"],
        box_detections_per_img=cfg["detections_per_img"],
        box_head=TwoMLPHead(fpn * 7 * 7, cfg["representation_size"]),
        box_predictor=FastRCNNPredictor(cfg["representation_size"], k),
        mask_head=MaskRCNNHeads(fpn, layers, 1),
        mask_predictor=MaskRCNNPredictor(layers[-1], layers[-1], k),
    )
    model.rpn.min_size = r["min_size"]
    return model.eval()


# taps with no noise floor (see the module docs), per image
NO_FLOOR = ["rpn.proposals", "rpn.scores", "roi_heads.boxes", "roi_heads.scores", "roi_heads.labels", "masks"]


def detect_with_taps(model, x, mask_threshold, given=None):
    """model([x]) with every stage copied out by hooks; returns (taps, output).
    `given`: the taps of another run of the same image (the f32 one, for the
    float64 run): its `rpn.proposals`/`rpn.scores` replace this run's
    filtered proposals and its `roi_heads.boxes/scores/labels` this run's
    detections, converted to x's dtype, so the heads run on the same rows."""
    cap = {}
    hooks = []

    def grab(name, f=lambda o: o):
        def hook(_m, _i, out):
            cap[name] = f(out)
        return hook

    m, rh = model, model.roi_heads
    hooks.append(m.transform.register_forward_hook(grab("transform", lambda o: o[0].tensors.clone())))
    hooks.append(m.backbone.body.register_forward_hook(grab("body", lambda o: [v.clone() for v in o.values()])))
    hooks.append(m.backbone.register_forward_hook(grab("fpn", lambda o: [(k, v.clone()) for k, v in o.items()])))
    hooks.append(rh.box_roi_pool.register_forward_hook(grab("box_roi_pool")))
    hooks.append(rh.box_head.register_forward_hook(grab("box_head")))
    hooks.append(rh.box_predictor.register_forward_hook(grab("box_predictor")))
    hooks.append(rh.mask_roi_pool.register_forward_hook(grab("mask_roi_pool")))
    hooks.append(rh.mask_head.register_forward_hook(grab("mask_head")))
    hooks.append(rh.mask_predictor.register_forward_hook(grab("mask_logits")))
    orig_filter, orig_post_det, orig_post = m.rpn.filter_proposals, rh.postprocess_detections, m.transform.postprocess

    def filter_proposals(*a, **kw):
        boxes, scores = orig_filter(*a, **kw)
        if given is not None:
            boxes, scores = [given["rpn.proposals"].to(x.dtype)], [given["rpn.scores"].to(x.dtype)]
        cap["proposals"], cap["proposal_scores"] = boxes[0].clone(), scores[0].clone()
        return boxes, scores

    def postprocess_detections(*a, **kw):
        boxes, scores, labels = orig_post_det(*a, **kw)
        if given is not None:
            boxes, scores = [given["roi_heads.boxes"].to(x.dtype)], [given["roi_heads.scores"].to(x.dtype)]
            labels = [given["roi_heads.labels"].to(labels[0].dtype)]
        cap["det"] = (boxes[0].clone(), scores[0].clone(), labels[0].clone())
        return boxes, scores, labels

    def postprocess(result, image_shapes, original_sizes):
        cap["mask_probs"] = result[0]["masks"][:, 0].clone()
        return orig_post(result, image_shapes, original_sizes)

    m.rpn.filter_proposals, rh.postprocess_detections, m.transform.postprocess = \
        filter_proposals, postprocess_detections, postprocess
    try:
        with torch.no_grad():
            out = model([x])[0]
    finally:
        for h in hooks:
            h.remove()
        m.rpn.filter_proposals, rh.postprocess_detections, m.transform.postprocess = \
            orig_filter, orig_post_det, orig_post
    boxes, scores, labels = cap["det"]
    d = boxes.shape[0]
    own = cap["mask_logits"][torch.arange(d), labels]
    class_logits, box_regression = cap["box_predictor"]
    taps = [("transform", cap["transform"])]
    taps += [(f"backbone.body.layer{i + 1}", v) for i, v in enumerate(cap["body"])]
    taps += [(f"backbone.fpn.{k}", v) for k, v in cap["fpn"]]
    taps += [
        ("rpn.proposals", cap["proposals"]),
        ("rpn.scores", cap["proposal_scores"]),
        ("roi_heads.box_roi_pool", cap["box_roi_pool"]),
        ("roi_heads.box_head", cap["box_head"]),
        ("roi_heads.class_logits", class_logits),
        ("roi_heads.box_regression", box_regression),
        ("roi_heads.boxes", boxes),
        ("roi_heads.scores", scores),
        ("roi_heads.labels", labels.float()),
        ("roi_heads.mask_roi_pool", cap["mask_roi_pool"]),
        ("roi_heads.mask_head", cap["mask_head"]),
        ("roi_heads.mask_logits", own),
        ("roi_heads.mask_probs", cap["mask_probs"]),
        ("boxes", out["boxes"]),
        ("masks.probabilities", out["masks"][:, 0]),
        ("masks", (out["masks"][:, 0] > mask_threshold).to(torch.uint8)),
    ]
    assert torch.equal(out["labels"], labels) and torch.equal(out["scores"], scores)
    assert torch.allclose(own.sigmoid(), cap["mask_probs"], atol=1e-6)
    return taps, out


def roi_align_taps(dtype=torch.float32):
    """The RoIAlign cases, on the f32 map and boxes converted to `dtype`; (taps, inputs)."""
    g = torch.Generator().manual_seed(20260527)
    feats = torch.randn(2, 5, 13, 17, generator=g)
    rois = torch.tensor(ROI_ALIGN_ROIS, dtype=torch.float32)
    params = torch.tensor([[h, w, s, sr, float(a)] for h, w, s, sr, a in ROI_ALIGN_CASES], dtype=torch.float32)
    taps = []
    for j, (h, w, s, sr, a) in enumerate(ROI_ALIGN_CASES):
        taps.append((f"roi_align.{j}", roi_align(feats.to(dtype), rois.to(dtype), (h, w), s, sr, a)))
    return taps, {"roi_align.features": feats, "roi_align.rois": rois, "roi_align.params": params}


def run(args):
    sd = load_state_dict(args.weights)
    if CLASS_TENSOR not in sd:
        raise SystemExit(f"the checkpoint has no {CLASS_TENSOR}: not a torchvision Mask R-CNN")
    cfg = default_config(int(sd[CLASS_TENSOR].shape[0]))
    if args.config:
        with open(args.config) as f:
            cfg = merge(cfg, json.load(f))
    model = build(cfg)
    missing, unexpected = model.load_state_dict(sd, strict=False)
    unexpected = [k for k in unexpected if not k.endswith("num_batches_tracked")]
    if missing or unexpected:
        raise SystemExit(f"the checkpoint does not match the network: missing {missing[:8]}, "
                         f"unexpected {unexpected[:8]}")
    if not args.image:
        raise SystemExit("give the images to run on with --image")
    images = read_images(args.image)

    def all_taps(dtype, given=None):
        """Every tap with the network and inputs in `dtype`; `given`: the f32
        run's taps, whose proposals and detections the heads then run on."""
        taps = []
        for i, img in enumerate(images):
            p = f"image{i}."
            own = None if given is None else {n[len(p):]: v for n, v in given if n.startswith(p)}
            t, out = detect_with_taps(model, to_tensor(img, dtype), cfg["mask_threshold"], own)
            taps += [(p + n, v) for n, v in t]
            print(f"image {i}{' (float64)' if dtype == torch.float64 else ''}: {img.shape[1]}x{img.shape[0]}, "
                  f"{dict(t)['rpn.proposals'].shape[0]} proposals, {out['boxes'].shape[0]} detections")
        ra, inputs = roi_align_taps(dtype)
        return taps + ra, inputs

    taps, inputs = all_taps(torch.float32)
    floors = None
    if common.NOISE_FLOOR:
        model.double()
        taps64, _ = all_taps(torch.float64, given=taps)
        floors = noise_floors(taps, taps64, exclude=[f"image*.{n}" for n in NO_FLOOR])
    write_reference(args.out, "maskrcnn", images, taps, inputs=inputs, config=cfg,
                    reference="torchvision.models.detection.MaskRCNN (eval) on ToTensor(img), one image per "
                              "call, stages copied by forward hooks; torchvision.ops.roi_align",
                    floors=floors)
