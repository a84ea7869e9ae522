"""Generate the S²A-Net parity fixtures under tests/fixtures/s2anet/.

Run from the repository root:  .venv/bin/python tools/parity/s2anet.py

mmcv (which mmrotate needs) does not install here: its PyPI releases are
source-only and need CUDA-era build steps. So this file is a torch
re-implementation of mmrotate 0.3.4's S²A-Net inference path, written from
its source (open-mmlab/mmrotate v0.3.4: models/detectors/s2anet.py,
models/detectors/utils.py (AlignConv), models/dense_heads/
{rotated_retina_head,odm_refine_head,rotated_anchor_head}.py,
models/utils/{orconv,ripool}.py, core/bbox/coder/delta_xywha_rbbox_coder.py,
core/bbox/transforms.py (norm_angle), core/anchor/anchor_generator.py,
core/post_processing/bbox_nms_rotated.py; mmdet 2.x FPN and ResNet) and
mmcv 1.7's CPU kernels (ops/csrc/pytorch/cpu/active_rotated_filter.cpp,
nms_rotated.cpp): the deformable convolution is
`torchvision.ops.deform_conv2d` (same offset layout and bilinear rule as
mmcv's DeformConv2d), the active rotating filter and rotated NMS are ports
of mmcv's CPU loops, the rotated IoU is shapely's exact polygon
intersection. The ports are checked against hand-computed cases before
anything is written (`self_checks`). The test pipeline's resize is
cv2.resize(INTER_LINEAR) as mmcv's imrescale calls it.

The network is tiny: torchvision's Bottleneck ResNet with every stage's
planes divided by 16 and one block per stage (stem 64), FPN and heads 32
wide, 2 classes; kaiming-normal convolutions, random batch-norm statistics,
FPN outputs scaled to unit std and head output layers rescaled on the first
image so FAM/ODM deltas are O(0.3)
and many scores pass the 0.05 threshold (random-init scores would all be
~0.5 or all ~0). Seeded, one thread. Files written:

  tiny.json                  S2ANetConfig (tog-s2anet's serde layout)
  tiny.pth                   torch.save(state_dict), mmrotate names, with
                             odm_head.or_conv.indices (int32, 1-based)
  tiny.safetensors           the same tensors without the indices buffer
  io_{0,1}.safetensors       image (uint8 HWC original), resized (uint8 HWC,
                             cv2; the network input is its normalized, padded
                             copy, recomputed identically on the Rust side),
                             geometry [resized_h, resized_w, w_scale, h_scale],
                             per level l: rois_l (HW,5), aligned_l (1,C,H,W),
                             scores_l (HW, classes, sigmoid), deltas_l (HW,5);
                             dets (n,5), det_scores (n), det_labels (n)
  arf.safetensors            weight (3,4,1,3,3), indices (1,3,3,8) int32,
                             expanded (24,4,3,3) — mmcv's active_rotated_filter
  deform.safetensors         x, offset, weight, bias, out for 2 cases
                             (torchvision.ops.deform_conv2d)
  resize.safetensors         src (23x37 uint8) and cv2 INTER_LINEAR resizes
                             to 111x70, 20x13, 64x40, 37x12 (out_0..3)
"""
import argparse
import json
import math
import os

import cv2
import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F
from safetensors.torch import save_file
from shapely.geometry import Polygon
from torchvision.models.resnet import Bottleneck, ResNet
from torchvision.ops import deform_conv2d

OUT = "tests/fixtures/s2anet"
SEED = 20261216
MEAN = np.array([123.675, 116.28, 103.53])
STD = np.array([58.395, 57.12, 57.375])


# --------------------------------------------------------------------------- geometry


def norm_angle(a, version="le135"):
    """mmrotate core/bbox/transforms.py norm_angle."""
    if version == "le135":
        return (a + np.pi / 4) % np.pi - np.pi / 4
    if version == "le90":
        return (a + np.pi / 2) % np.pi - np.pi / 2
    raise ValueError(version)


def delta2bbox(rois, deltas, max_shape=None, version="le135"):
    """DeltaXYWHAOBBoxCoder.decode with S²A-Net's settings (norm_factor 1, proj_xy,
    means 0, stds 1, no edge swap, wh_ratio_clip 16/1000)."""
    dx, dy, dw, dh, da = [deltas[:, i] for i in range(5)]
    da = da * (1 * np.pi)
    px, py, pw, ph, pa = [rois[:, i] for i in range(5)]
    max_ratio = np.abs(np.log(16 / 1000))
    dw = dw.clamp(min=-max_ratio, max=max_ratio)
    dh = dh.clamp(min=-max_ratio, max=max_ratio)
    gw = pw * dw.exp()
    gh = ph * dh.exp()
    gx = dx * pw * torch.cos(pa) - dy * ph * torch.sin(pa) + px
    gy = dx * pw * torch.sin(pa) + dy * ph * torch.cos(pa) + py
    ga = norm_angle(pa + da, version)
    if max_shape is not None:
        gx = gx.clamp(min=0, max=max_shape[1] - 1)
        gy = gy.clamp(min=0, max=max_shape[0] - 1)
    return torch.stack([gx, gy, gw, gh, ga], dim=-1)


def level_anchors(h, w, stride, scale=4.0):
    """mmdet AnchorGenerator (centre offset 0, one square of scale·stride) as mmrotate's
    RotatedAnchorGenerator turns it into (x, y, w, h, 0)."""
    half = 0.5 * stride * scale
    base = torch.tensor([-half, -half, half, half])
    sx = torch.arange(0, w) * stride
    sy = torch.arange(0, h) * stride
    yy, xx = torch.meshgrid(sy, sx, indexing="ij")
    shifts = torch.stack([xx.reshape(-1), yy.reshape(-1), xx.reshape(-1), yy.reshape(-1)], 1).float()
    a = base[None] + shifts
    xy = (a[:, 2:] + a[:, :2]) / 2
    wh = a[:, 2:] - a[:, :2]
    return torch.cat([xy, wh, torch.zeros(len(a), 1)], 1)


def polygon(b):
    x, y, w, h, a = [float(v) for v in b]
    c, s = math.cos(a), math.sin(a)
    pts = []
    for sx, sy in ((-0.5, -0.5), (0.5, -0.5), (0.5, 0.5), (-0.5, 0.5)):
        px, py = sx * w, sy * h
        pts.append((x + c * px - s * py, y + s * px + c * py))
    return Polygon(pts)


def rotated_iou(a, b):
    pa, pb = polygon(a), polygon(b)
    inter = pa.intersection(pb).area
    union = pa.area + pb.area - inter
    return inter / union if union > 0 else 0.0


def nms_rotated(dets, scores, iou_thr):
    """Port of mmcv nms_rotated_cpu_kernel: visit by descending score, suppress
    a later box when IoU >= iou_threshold (the source compares `ovr >= iou_threshold`)."""
    order = torch.sort(scores, descending=True, stable=True).indices.tolist()
    suppressed = [False] * len(order)
    keep = []
    for _i, i in enumerate(order):
        if suppressed[i]:
            continue
        keep.append(i)
        for j in order[_i + 1:]:
            if suppressed[j]:
                continue
            if rotated_iou(dets[i], dets[j]) >= iou_thr:
                suppressed[j] = True
    return torch.tensor(keep, dtype=torch.long)


def multiclass_nms_rotated(bboxes, scores, score_thr, iou_thr, max_num):
    """mmrotate core/post_processing/bbox_nms_rotated.py (scores without the
    dummy background column here)."""
    num_classes = scores.size(1)
    bb = bboxes[:, None].expand(scores.size(0), num_classes, 5).reshape(-1, 5)
    labels = torch.arange(num_classes).view(1, -1).expand_as(scores).reshape(-1)
    sc = scores.reshape(-1)
    inds = (sc > score_thr).nonzero(as_tuple=False).squeeze(1)
    bb, sc, labels = bb[inds], sc[inds], labels[inds]
    if bb.numel() == 0:
        return bb, sc, labels
    max_coordinate = bb[:, :2].max() + bb[:, 2:4].max()
    offsets = labels.to(bb) * (max_coordinate + 1)
    for_nms = bb.clone()
    for_nms[:, :2] = for_nms[:, :2] + offsets[:, None]
    keep = nms_rotated(for_nms, sc, iou_thr)
    keep = keep[:max_num]
    return bb[keep], sc[keep], labels[keep]


# --------------------------------------------------------------------------- ORConv / ARF


KERNEL_INDICES = {
    1: {a: (1,) for a in range(0, 360, 45)},
    3: {
        0: (1, 2, 3, 4, 5, 6, 7, 8, 9),
        45: (2, 3, 6, 1, 5, 9, 4, 7, 8),
        90: (3, 6, 9, 2, 5, 8, 1, 4, 7),
        135: (6, 9, 8, 3, 5, 7, 2, 1, 4),
        180: (9, 8, 7, 6, 5, 4, 3, 2, 1),
        225: (8, 7, 4, 9, 5, 1, 6, 3, 2),
        270: (7, 4, 1, 8, 5, 2, 9, 6, 3),
        315: (4, 1, 2, 7, 5, 3, 8, 9, 6),
    },
}


def orconv_indices(n_ori, n_rot, k):
    """mmrotate ORConv2d.get_indices."""
    d_ori, d_rot = 360 / n_ori, 360 / n_rot
    ind = torch.zeros(n_ori * k * k, n_rot, dtype=torch.int32)
    for i in range(n_ori):
        for j in range(k * k):
            for r in range(n_rot):
                angle = d_rot * r
                layer = (i + math.floor(angle / d_ori)) % n_ori
                kernel = KERNEL_INDICES[k][int(angle)][j]
                ind[i * k * k + j, r] = int(layer * k * k + kernel)
    return ind.view(n_ori, k, k, n_rot)


def active_rotated_filter(weight, indices):
    """Port of mmcv active_rotated_filter_forward_cpu_kernel."""
    o, i_, n_ori, kh, kw = weight.shape
    n_rot = indices.shape[3]
    n_entry = n_ori * kh * kw
    w = weight.reshape(o, i_, n_entry)
    ind = indices.reshape(n_entry, n_rot).long() - 1
    out = torch.zeros(o, n_rot, i_, n_entry, dtype=weight.dtype)
    for l in range(n_entry):
        for r in range(n_rot):
            out[:, r, :, ind[l, r]] = w[:, :, l]
    return out.reshape(o * n_rot, i_ * n_ori, kh, kw)


# --------------------------------------------------------------------------- network


class NarrowResNet(ResNet):
    """torchvision's ResNet (= mmdet's ResNet, style='pytorch') with every stage's planes divided by 16."""

    def _make_layer(self, block, planes, blocks, stride=1, dilate=False):
        return super()._make_layer(block, planes // 16, blocks, stride, dilate)


class ConvModule(nn.Module):
    """mmcv ConvModule without norm: conv (+bias) then optional ReLU; key `.conv`."""

    def __init__(self, cin, cout, k, stride=1, padding=0, relu=True):
        super().__init__()
        self.conv = nn.Conv2d(cin, cout, k, stride=stride, padding=padding)
        self.relu = relu

    def forward(self, x):
        x = self.conv(x)
        return F.relu(x) if self.relu else x


class FPN(nn.Module):
    """mmdet FPN, start_level=1, add_extra_convs='on_input', num_outs=5, no activations."""

    def __init__(self, in_channels, out):
        super().__init__()
        self.lateral_convs = nn.ModuleList([ConvModule(c, out, 1, relu=False) for c in in_channels[1:]])
        self.fpn_convs = nn.ModuleList([ConvModule(out, out, 3, padding=1, relu=False) for _ in in_channels[1:]])
        self.fpn_convs.append(ConvModule(in_channels[-1], out, 3, stride=2, padding=1, relu=False))
        self.fpn_convs.append(ConvModule(out, out, 3, stride=2, padding=1, relu=False))

    def forward(self, inputs):
        lat = [conv(inputs[i + 1]) for i, conv in enumerate(self.lateral_convs)]
        for i in range(len(lat) - 1, 0, -1):
            lat[i - 1] = lat[i - 1] + F.interpolate(lat[i], size=lat[i - 1].shape[2:], mode="nearest")
        outs = [self.fpn_convs[i](lat[i]) for i in range(len(lat))]
        outs.append(self.fpn_convs[len(lat)](inputs[-1]))
        outs.append(self.fpn_convs[len(lat) + 1](outs[-1]))
        return outs


class FamHead(nn.Module):
    """RotatedRetinaHead (stacked_convs 2, one anchor)."""

    def __init__(self, cin, feat, classes, stacked=2):
        super().__init__()
        self.cls_convs = nn.ModuleList([ConvModule(cin if i == 0 else feat, feat, 3, padding=1) for i in range(stacked)])
        self.reg_convs = nn.ModuleList([ConvModule(cin if i == 0 else feat, feat, 3, padding=1) for i in range(stacked)])
        self.retina_cls = nn.Conv2d(feat, classes, 3, padding=1)
        self.retina_reg = nn.Conv2d(feat, 5, 3, padding=1)

    def forward(self, x):
        c, r = x, x
        for m in self.cls_convs:
            c = m(c)
        for m in self.reg_convs:
            r = m(r)
        return self.retina_cls(c), self.retina_reg(r)


class DeformConv(nn.Module):
    """mmcv DeformConv2d (no bias, deform_groups 1) through torchvision.ops.deform_conv2d."""

    def __init__(self, ch, k=3):
        super().__init__()
        self.weight = nn.Parameter(torch.empty(ch, ch, k, k))
        self.pad = (k - 1) // 2

    def forward(self, x, offset):
        return deform_conv2d(x, offset, self.weight, None, padding=(self.pad, self.pad))


class AlignConv(nn.Module):
    """mmrotate models/detectors/utils.py AlignConv."""

    def __init__(self, ch, stride, k=3):
        super().__init__()
        self.deform_conv = DeformConv(ch, k)
        self.stride = stride
        self.k = k

    def get_offset(self, anchors, size, stride):
        feat_h, feat_w = size
        pad = (self.k - 1) // 2
        idx = torch.arange(-pad, pad + 1, dtype=anchors.dtype)
        yy, xx = torch.meshgrid(idx, idx, indexing="ij")
        xx, yy = xx.reshape(-1), yy.reshape(-1)
        xc = torch.arange(0, feat_w, dtype=anchors.dtype)
        yc = torch.arange(0, feat_h, dtype=anchors.dtype)
        yc, xc = torch.meshgrid(yc, xc, indexing="ij")
        xc, yc = xc.reshape(-1), yc.reshape(-1)
        x_conv = xc[:, None] + xx
        y_conv = yc[:, None] + yy
        x_ctr, y_ctr, w, h, a = torch.unbind(anchors, dim=1)
        x_ctr, y_ctr, w, h = x_ctr / stride, y_ctr / stride, w / stride, h / stride
        cos, sin = torch.cos(a), torch.sin(a)
        dw, dh = w / self.k, h / self.k
        x, y = dw[:, None] * xx, dh[:, None] * yy
        xr = cos[:, None] * x - sin[:, None] * y
        yr = sin[:, None] * x + cos[:, None] * y
        x_anchor, y_anchor = xr + x_ctr[:, None], yr + y_ctr[:, None]
        offset = torch.stack([y_anchor - y_conv, x_anchor - x_conv], dim=-1)
        return offset.reshape(anchors.size(0), -1).permute(1, 0).reshape(-1, feat_h, feat_w)

    def forward(self, x, anchors):
        h, w = x.shape[2:]
        offset = self.get_offset(anchors.reshape(-1, 5), (h, w), self.stride)[None]
        return F.relu(self.deform_conv(x, offset))


class AlignConvModule(nn.Module):
    def __init__(self, ch, strides):
        super().__init__()
        self.ac = nn.ModuleList([AlignConv(ch, s) for s in strides])


class ORConv2d(nn.Module):
    """mmrotate ORConv2d, arf_config (1, 8), 3x3, padding 1, bias of out·8."""

    def __init__(self, cin, filters, n_rot=8):
        super().__init__()
        self.weight = nn.Parameter(torch.empty(filters, cin, 1, 3, 3))
        self.bias = nn.Parameter(torch.zeros(filters * n_rot))
        self.register_buffer("indices", orconv_indices(1, n_rot, 3))
        nn.init.normal_(self.weight, 0, math.sqrt(2.0 / (cin * 9)))

    def forward(self, x):
        return F.conv2d(x, active_rotated_filter(self.weight, self.indices), self.bias, padding=1)


class OdmHead(nn.Module):
    """ODMRefineHead: or_conv, RotationInvariantPooling(·, 8), cls / reg branches."""

    def __init__(self, feat, classes, stacked=2):
        super().__init__()
        self.or_conv = ORConv2d(feat, feat // 8)
        self.cls_convs = nn.ModuleList([ConvModule(feat // 8 if i == 0 else feat, feat, 3, padding=1) for i in range(stacked)])
        self.reg_convs = nn.ModuleList([ConvModule(feat, feat, 3, padding=1) for _ in range(stacked)])
        self.odm_cls = nn.Conv2d(feat, classes, 3, padding=1)
        self.odm_reg = nn.Conv2d(feat, 5, 3, padding=1)

    def forward(self, x):
        or_feat = self.or_conv(x)
        n, c, h, w = or_feat.shape
        cls_feat = or_feat.view(n, -1, 8, h, w).max(dim=2)[0]
        reg_feat = or_feat
        for m in self.cls_convs:
            cls_feat = m(cls_feat)
        for m in self.reg_convs:
            reg_feat = m(reg_feat)
        return self.odm_cls(cls_feat), self.odm_reg(reg_feat)


class S2ANet(nn.Module):
    def __init__(self, cfg):
        super().__init__()
        b = cfg["backbone"]
        if b["widths"] == [64, 128, 256, 512]:
            self.backbone = ResNet(Bottleneck, b["layers"])
        else:
            assert b["widths"] == [4, 8, 16, 32]
            self.backbone = NarrowResNet(Bottleneck, b["layers"])
        del self.backbone.fc
        chans = [w * 4 for w in b["widths"]]
        self.neck = FPN(chans, cfg["fpn_channels"])
        feat, nc = cfg["feat_channels"], cfg["num_classes"]
        self.fam_head = FamHead(cfg["fpn_channels"], feat, nc)
        self.align_conv = AlignConvModule(feat, cfg["strides"])
        self.odm_head = OdmHead(feat, nc)
        self.cfg = cfg

    def backbone_features(self, x):
        r = self.backbone
        x = r.maxpool(r.relu(r.bn1(r.conv1(x))))
        c2 = r.layer1(x)
        c3 = r.layer2(c2)
        c4 = r.layer3(c3)
        c5 = r.layer4(c4)
        return self.neck([c2, c3, c4, c5])

    def fam_rois(self, feats):
        """FAM forward + refine_bboxes (decode without max_shape, per level)."""
        rois = []
        for lvl, x in enumerate(feats):
            _, reg = self.fam_head(x)
            anchors = level_anchors(x.shape[2], x.shape[3], self.cfg["strides"][lvl], self.cfg["anchor_scale"])
            rois.append(delta2bbox(anchors, reg[0].permute(1, 2, 0).reshape(-1, 5), None, self.cfg["angle_version"]))
        return rois

    def forward_levels(self, x):
        feats = self.backbone_features(x)
        rois = self.fam_rois(feats)
        levels = []
        for x_l, r_l, ac in zip(feats, rois, self.align_conv.ac):
            aligned = ac(x_l, r_l)
            cls, reg = self.odm_head(aligned)
            levels.append((r_l, aligned, cls, reg))
        return levels

    def get_bboxes(self, levels, img_shape, scale_factor):
        """RotatedAnchorHead._get_bboxes_single with rescale=True and the ODM rois as anchors."""
        t = self.cfg["test"]
        nc = self.cfg["num_classes"]
        mb, ms = [], []
        for rois, _, cls, reg in levels:
            scores = cls[0].permute(1, 2, 0).reshape(-1, nc).sigmoid()
            deltas = reg[0].permute(1, 2, 0).reshape(-1, 5)
            anchors = rois
            if scores.shape[0] > t["nms_pre"]:
                max_scores, _ = scores.max(dim=1)
                _, topk = max_scores.topk(t["nms_pre"])
                anchors, deltas, scores = anchors[topk], deltas[topk], scores[topk]
            mb.append(delta2bbox(anchors, deltas, img_shape, self.cfg["angle_version"]))
            ms.append(scores)
        mb = torch.cat(mb)
        mb[:, :4] = mb[:, :4] / mb.new_tensor(scale_factor)
        ms = torch.cat(ms)
        return multiclass_nms_rotated(mb, ms, t["score_thr"], t["iou_thr"], t["max_per_img"])


# --------------------------------------------------------------------------- preprocessing


def rescale_size(w, h, scale):
    """mmcv rescale_size((w, h), (scale, scale))."""
    factor = min(scale / max(h, w), scale / min(h, w))
    return int(w * float(factor) + 0.5), int(h * float(factor) + 0.5)


def prepare(rgb, scale, divisor):
    """RResize (mmcv imrescale, cv2 INTER_LINEAR) → Normalize (to_rgb; (v − mean)·(1/std)) → Pad."""
    h, w = rgb.shape[:2]
    nw, nh = rescale_size(w, h, scale)
    resized = cv2.resize(rgb, (nw, nh), interpolation=cv2.INTER_LINEAR)
    img = resized.astype(np.float32)
    img = (img - MEAN.astype(np.float32)) * (1 / STD).astype(np.float32)
    ph, pw = -(-nh // divisor) * divisor, -(-nw // divisor) * divisor
    padded = np.zeros((ph, pw, 3), np.float32)
    padded[:nh, :nw] = img
    scale_factor = np.array([nw / w, nh / h, nw / w, nh / h], dtype=np.float32)
    x = torch.from_numpy(padded).permute(2, 0, 1)[None].contiguous()
    return resized, x, (nh, nw), scale_factor


# --------------------------------------------------------------------------- self checks


def self_checks():
    k = torch.arange(9, dtype=torch.float32).view(1, 1, 1, 3, 3)
    e = active_rotated_filter(k, orconv_indices(1, 8, 3)).view(8, 9)
    assert e[0].tolist() == list(range(9))
    assert e[1].tolist() == [3, 0, 1, 6, 4, 2, 7, 8, 5], e[1]
    assert e[2].tolist() == np.rot90(np.arange(9).reshape(3, 3), -1).reshape(-1).tolist()
    assert e[4].tolist() == list(range(8, -1, -1))
    # NMS: [0,2]x[0,1] vs [0,1]x[0,1] have IoU exactly 1/2: suppressed at thr 0.5, kept above it.
    boxes = torch.tensor([[1.0, 0.5, 2.0, 1.0, 0.0], [0.5, 0.5, 1.0, 1.0, 0.0], [10.0, 10.0, 1.0, 1.0, 0.3]])
    scores = torch.tensor([0.9, 0.8, 0.7])
    assert nms_rotated(boxes, scores, 0.5).tolist() == [0, 2]
    assert nms_rotated(boxes, scores, 0.51).tolist() == [0, 1, 2]
    # A square turned 45° about its centre: IoU = (2·(√2−1))/(2 − 2(√2−1))... checked numerically:
    # octagon area of two unit squares (one rotated 45°) is 2(√2−1).
    inter = 2 * (math.sqrt(2) - 1)
    assert abs(rotated_iou([0, 0, 1, 1, 0], [0, 0, 1, 1, math.pi / 4]) - inter / (2 - inter)) < 1e-9
    # Decode: zero deltas return the prior; le135 wraps 3π/4 + 0.1 to −π/4 + 0.1.
    prior = torch.tensor([[10.0, 20.0, 8.0, 4.0, 0.5]])
    assert torch.allclose(delta2bbox(prior, torch.zeros(1, 5)), prior)
    d = delta2bbox(torch.tensor([[0.0, 0.0, 1.0, 1.0, 3 * math.pi / 4]]), torch.tensor([[0.0, 0.0, 0.0, 0.0, 0.1 / math.pi]]))
    assert abs(float(d[0, 4]) - (-math.pi / 4 + 0.1)) < 1e-5
    # Deformable conv: zero offsets = conv2d; an integer offset of +1 in x = conv2d of the shifted input.
    x = torch.randn(1, 3, 6, 7)
    w = torch.randn(4, 3, 3, 3)
    off = torch.zeros(1, 18, 6, 7)
    assert torch.allclose(deform_conv2d(x, off, w, padding=(1, 1)), F.conv2d(x, w, padding=1), atol=1e-5)
    off[:, 1::2] = 1.0
    shifted = torch.cat([x[..., 1:], torch.zeros(1, 3, 6, 1)], 3)
    # (column 0's left taps read x[0] instead of the padding, so compare from column 1)
    got = deform_conv2d(x, off, w, padding=(1, 1))[..., 1:]
    assert torch.allclose(got, F.conv2d(shifted, w, padding=1)[..., 1:], atol=1e-5)
    # Anchors: one 4s square per location, row-major.
    a = level_anchors(2, 3, 8)
    assert a[4].tolist() == [8.0, 8.0, 32.0, 32.0, 0.0]
    print("self checks passed")


# --------------------------------------------------------------------------- fixtures


def tiny_config():
    return {
        "backbone": {"block": "bottleneck", "layers": [1, 1, 1, 1], "widths": [4, 8, 16, 32],
                     "stem_width": 64, "width_per_group": 64, "num_classes": None, "bn_eps": 1e-5},
        "fpn_channels": 32, "feat_channels": 32, "stacked_convs": 2, "num_classes": 2,
        "strides": [8, 16, 32, 64, 128], "anchor_scale": 4.0, "angle_version": "le135",
        "test_scale": 256, "pad_divisor": 32,
        "test": {"nms_pre": 200, "score_thr": 0.05, "iou_thr": 0.1, "max_per_img": 60},
    }


def full_config():
    c = tiny_config()
    c["backbone"] = {"block": "bottleneck", "layers": [3, 4, 6, 3], "widths": [64, 128, 256, 512],
                     "stem_width": 64, "width_per_group": 64, "num_classes": None, "bn_eps": 1e-5}
    c.update({"fpn_channels": 256, "feat_channels": 256, "num_classes": 1, "test_scale": 1024})
    c["test"] = {"nms_pre": 2000, "score_thr": 0.05, "iou_thr": 0.1, "max_per_img": 2000}
    return c


def randomise(model):
    with torch.no_grad():
        for m in model.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, nonlinearity="relu")
                if m.bias is not None:
                    m.bias.normal_(0.0, 0.1)
            elif isinstance(m, nn.BatchNorm2d):
                m.weight.uniform_(0.5, 1.5)
                m.bias.normal_(0.0, 0.2)
                m.running_mean.normal_(0.0, 0.2)
                m.running_var.uniform_(0.5, 2.0)
            elif isinstance(m, DeformConv):
                nn.init.kaiming_normal_(m.weight, nonlinearity="relu")
            elif isinstance(m, ORConv2d):
                m.bias.normal_(0.0, 0.1)


def calibrate(model, x):
    """Scale the head output layers on one input: FAM/ODM deltas std ~0.3/0.2, ODM logits std 1.5 around −1.5."""
    with torch.no_grad():
        # FPN outputs to unit scale first (random BN statistics leave P3..P7 at ~10-20), so
        # every later tolerance is relative to O(1) activations.
        for i, conv in enumerate(model.neck.fpn_convs):
            p = model.backbone_features(x)[i]
            conv.conv.weight.div_(p.std())
            conv.conv.bias.div_(p.std())
        feats = model.backbone_features(x)
        regs = torch.cat([model.fam_head(f)[1].flatten() for f in feats])
        model.fam_head.retina_reg.weight.mul_(0.3 / regs.std())
        model.fam_head.retina_reg.bias.zero_()
        levels = model.forward_levels(x)
        cls = torch.cat([l[2].flatten() for l in levels])
        reg = torch.cat([l[3].flatten() for l in levels])
        model.odm_head.odm_cls.weight.mul_(1.5 / cls.std())
        model.odm_head.odm_cls.bias.fill_(-1.5)
        model.odm_head.odm_reg.weight.mul_(0.2 / reg.std())
        model.odm_head.odm_reg.bias.zero_()


def synthetic_image(h, w, rng):
    """Smooth colour gradients plus a few bars: varied content for the detector."""
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    img = np.stack([
        127 + 100 * np.sin(xx / 9.0 + rng.uniform(0, 6)),
        127 + 100 * np.cos(yy / 7.0 + rng.uniform(0, 6)),
        127 + 100 * np.sin((xx + yy) / 13.0),
    ], -1)
    for _ in range(6):
        cx, cy = rng.uniform(0, w), rng.uniform(0, h)
        a = rng.uniform(0, np.pi)
        d = np.abs(-(xx - cx) * np.sin(a) + (yy - cy) * np.cos(a))
        along = np.abs((xx - cx) * np.cos(a) + (yy - cy) * np.sin(a))
        img[(d < rng.uniform(2, 6)) & (along < rng.uniform(10, 40))] = rng.uniform(0, 255, 3)
    return np.clip(img, 0, 255).astype(np.uint8)


def arf_fixture():
    g = torch.Generator().manual_seed(SEED + 1)
    w = torch.randn(3, 4, 1, 3, 3, generator=g)
    ind = orconv_indices(1, 8, 3)
    return {"weight": w, "indices": ind.contiguous(), "expanded": active_rotated_filter(w, ind).contiguous()}


def deform_fixture():
    g = torch.Generator().manual_seed(SEED + 2)
    out = {}
    cases = [((1, 6, 5, 7), 4, 1, 1, 1), ((1, 5, 9, 8), 3, 2, 2, 2)]
    for i, (shape, cout, stride, pad, dil) in enumerate(cases):
        x = torch.randn(*shape, generator=g)
        cin, h, w = shape[1:]
        oh = (h + 2 * pad - dil * 2 - 1) // stride + 1
        ow = (w + 2 * pad - dil * 2 - 1) // stride + 1
        # Offsets up to ±3 pixels: many taps fall partly or wholly outside the map.
        off = (torch.rand(1, 18, oh, ow, generator=g) - 0.5) * 6
        wt = torch.randn(cout, cin, 3, 3, generator=g)
        b = torch.randn(cout, generator=g)
        y = deform_conv2d(x, off, wt, b, stride=stride, padding=pad, dilation=dil)
        out.update({f"x_{i}": x, f"offset_{i}": off, f"weight_{i}": wt, f"bias_{i}": b, f"out_{i}": y,
                    f"spec_{i}": torch.tensor([stride, pad, dil], dtype=torch.int64)})
    return out


def resize_fixture():
    """cv2.resize INTER_LINEAR of one random image to up- and downscaled sizes."""
    rng = np.random.default_rng(SEED + 3)
    src = rng.integers(0, 256, (23, 37, 3), dtype=np.uint8)
    out = {"src": torch.from_numpy(src)}
    for k, (w, h) in enumerate([(111, 70), (20, 13), (64, 40), (37, 12)]):
        out[f"out_{k}"] = torch.from_numpy(cv2.resize(src, (w, h), interpolation=cv2.INTER_LINEAR))
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default=OUT)
    args = ap.parse_args()
    torch.manual_seed(SEED)
    torch.set_num_threads(1)
    self_checks()
    os.makedirs(args.out, exist_ok=True)
    cfg = tiny_config()
    model = S2ANet(cfg).eval()
    randomise(model)
    rng = np.random.default_rng(SEED)
    images = [synthetic_image(120, 160, rng), synthetic_image(200, 90, rng)]
    prepared = [prepare(im, cfg["test_scale"], cfg["pad_divisor"]) for im in images]
    calibrate(model, prepared[0][1])
    sd = {k: v.contiguous() for k, v in model.state_dict().items()}
    torch.save(sd, os.path.join(args.out, "tiny.pth"))
    save_file({k: v for k, v in sd.items() if not k.endswith("or_conv.indices") and "num_batches" not in k},
              os.path.join(args.out, "tiny.safetensors"))
    with open(os.path.join(args.out, "tiny.json"), "w") as f:
        json.dump(cfg, f, indent=1)
    with torch.no_grad():
        for i, (im, (resized, x, img_shape, sf)) in enumerate(zip(images, prepared)):
            levels = model.forward_levels(x)
            dets, scores, labels = model.get_bboxes(levels, img_shape, sf)
            t = {"image": torch.from_numpy(im), "resized": torch.from_numpy(resized),
                 "geometry": torch.tensor([img_shape[0], img_shape[1], sf[0], sf[1]], dtype=torch.float32),
                 "dets": dets.contiguous(), "det_scores": scores.contiguous(), "det_labels": labels.contiguous()}
            for l, (rois, aligned, cls, reg) in enumerate(levels):
                nc = cls.shape[1]
                t[f"rois_{l}"] = rois.contiguous()
                t[f"aligned_{l}"] = aligned.contiguous()
                t[f"scores_{l}"] = cls[0].permute(1, 2, 0).reshape(-1, nc).sigmoid().contiguous()
                t[f"deltas_{l}"] = reg[0].permute(1, 2, 0).reshape(-1, 5).contiguous()
            save_file(t, os.path.join(args.out, f"io_{i}.safetensors"))
            print(f"  |P| max {max(float(a.abs().max()) for _, a, _, _ in levels):.2f}")
            n_pass = sum(int((t[f"scores_{l}"] > 0.05).sum()) for l in range(5))
            print(f"image {i}: {im.shape[1]}x{im.shape[0]} -> input {tuple(x.shape)}; "
                  f"{n_pass} (box, class) above 0.05, {len(dets)} detections after NMS")
    save_file(arf_fixture(), os.path.join(args.out, "arf.safetensors"))
    save_file(deform_fixture(), os.path.join(args.out, "deform.safetensors"))
    save_file(resize_fixture(), os.path.join(args.out, "resize.safetensors"))
    print("wrote", args.out)


if __name__ == "__main__":
    main()
