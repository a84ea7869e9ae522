#!/usr/bin/env python3
"""Fixtures for tog-sam, generated with Meta's `segment-anything` package.

Run from the repository root:

    .venv/bin/python tools/parity/sam.py [--steps N] [--reuse]

Builds a tiny SAM (ViT: img_size 256, patch 16, width 64, depth 2, 4 heads,
window 5 with global attention at block 1; prompt/decoder width 64), trains it
for a fixed number of steps (seeded, CPU, 1 thread, ~5 minutes) on synthetic
scenes of coloured shapes so that the automatic mask generator yields many
distinct masks (a random-weight SAM predicts one mask for every prompt),
calibrates it (see `calibrate`), rounds every weight to float16 and writes

- tests/fixtures/sam/tiny_sam.safetensors    the checkpoint (Meta key names, F16)
- tests/fixtures/sam/tiny_sam_hf.safetensors the same weights, transformers names (F16)
- tests/fixtures/sam/net.safetensors         preprocessing, embedding, decoder outputs
                                             (point, box and mask-input prompts)
- tests/fixtures/sam/amg.json                automatic-mask-generator outputs
- tests/fixtures/sam/amg_images.safetensors  the generator's input images

The weights are float16-exact, so the F16 files hold exactly the model the
reference outputs were computed with (in f32). `--reuse` skips training and
loads the committed tiny_sam.safetensors (already calibrated).
"""

import argparse
import json
import os
import sys
import time
from functools import partial

import numpy as np
import torch
import torch.nn.functional as F
from safetensors.torch import load_file, save_file

from segment_anything import SamAutomaticMaskGenerator, SamPredictor
from segment_anything.modeling import (
    ImageEncoderViT,
    MaskDecoder,
    PromptEncoder,
    Sam,
    TwoWayTransformer,
)

OUT = "tests/fixtures/sam"
IMG = 256
PATCH = 16
DIM = 64  # prompt / decoder width
PTS = 12  # training prompts per image
# The task the tiny model learns: multimask output k of a point prompt is the
# disk of radius RADII[k] around the point (clipped to the image), the
# single-mask output the middle one. It is position-only, so a few minutes of
# CPU training make every point predict its own masks, which is all the
# generator's parity test needs.
RADII = (16.0, 32.0, 56.0)
CAP, CAP_W = 10.0, 1e-2  # training keeps |mask logits| near or below CAP
REG_W = 1.0  # weight of the regression of low-res logits to ±CAP
YY, XX = np.mgrid[0:IMG, 0:IMG].astype(np.float64) + 0.5


def build():
    grid = IMG // PATCH
    enc = ImageEncoderViT(
        img_size=IMG,
        patch_size=PATCH,
        embed_dim=64,
        depth=2,
        num_heads=4,
        mlp_ratio=4,
        out_chans=DIM,
        qkv_bias=True,
        norm_layer=partial(torch.nn.LayerNorm, eps=1e-6),
        use_rel_pos=True,
        window_size=5,
        global_attn_indexes=(1,),
    )
    pe = PromptEncoder(
        embed_dim=DIM,
        image_embedding_size=(grid, grid),
        input_image_size=(IMG, IMG),
        mask_in_chans=16,
    )
    dec = MaskDecoder(
        num_multimask_outputs=3,
        transformer=TwoWayTransformer(depth=2, embedding_dim=DIM, mlp_dim=256, num_heads=4),
        transformer_dim=DIM,
        iou_head_depth=3,
        iou_head_hidden_dim=64,
    )
    sam = Sam(enc, pe, dec, pixel_mean=[123.675, 116.28, 103.53], pixel_std=[58.395, 57.12, 57.375])
    # Zero-initialised parameters (positions, norms) get random values so
    # every term of the forward pass is exercised.
    with torch.no_grad():
        for name, p in sam.named_parameters():
            if "rel_pos" in name or "pos_embed" in name:
                p.copy_(torch.randn_like(p) * 0.1)
            elif "norm" in name and name.endswith("weight"):
                p.copy_(1.0 + 0.1 * torch.randn_like(p))
            elif "norm" in name and name.endswith("bias"):
                p.copy_(0.1 * torch.randn_like(p))
    return sam


# ---------------------------------------------------------------- scenes

def scene(rng, h, w, n_shapes):
    """An RGB uint8 scene of coloured shapes and the per-shape visible masks."""
    bg = rng.integers(30, 220, size=3)
    img = np.empty((h, w, 3), np.float64)
    img[:] = bg
    img += rng.normal(0, 4, size=(h, w, 3))
    yy, xx = np.mgrid[0:h, 0:w]
    label = np.zeros((h, w), np.int32)
    for k in range(1, n_shapes + 1):
        kind = rng.integers(0, 3)
        cx, cy = rng.uniform(0, w), rng.uniform(0, h)
        s = rng.uniform(0.12, 0.3) * min(h, w)
        if kind == 0:
            m = (xx - cx) ** 2 / (s * rng.uniform(0.6, 1.4)) ** 2 + (yy - cy) ** 2 / (s * rng.uniform(0.6, 1.4)) ** 2 < 1
        elif kind == 1:
            a, b = s * rng.uniform(0.6, 1.5), s * rng.uniform(0.6, 1.5)
            m = (np.abs(xx - cx) < a) & (np.abs(yy - cy) < b)
        else:
            t = rng.uniform(0, 2 * np.pi)
            pts = [(cx + 1.3 * s * np.cos(t + i * 2 * np.pi / 3), cy + 1.3 * s * np.sin(t + i * 2 * np.pi / 3)) for i in range(3)]
            m = np.ones((h, w), bool)
            for i in range(3):
                (x0, y0), (x1, y1) = pts[i], pts[(i + 1) % 3]
                m &= (x1 - x0) * (yy - y0) - (y1 - y0) * (xx - x0) > 0
        color = rng.integers(0, 256, size=3)
        img[m] = color + rng.normal(0, 4, size=(int(m.sum()), 3))
        label[m] = k
    img = np.clip(np.round(img), 0, 255).astype(np.uint8)
    masks = [label == k for k in range(0, n_shapes + 1) if (label == k).sum() > 30]
    return img, masks


def train(sam, steps, rng):
    torch.manual_seed(1)
    opt = torch.optim.Adam(sam.parameters(), lr=1e-3)
    sam.train()
    t0 = time.time()
    for step in range(steps):
        imgs, targets, points, owners = [], [], [], []
        for b in range(4):
            h, w = (IMG, int(rng.integers(160, IMG + 1))) if rng.random() < 0.5 else (int(rng.integers(160, IMG + 1)), IMG)
            img, masks = scene(rng, h, w, int(rng.integers(3, 8)))
            x = torch.as_tensor(img).permute(2, 0, 1).float()
            imgs.append(sam.preprocess(x[None])[0])
            for _ in range(PTS):
                m = masks[int(rng.integers(0, len(masks)))]
                ys, xs = np.nonzero(m)
                i = int(rng.integers(0, len(ys)))
                px, py = xs[i] + rng.uniform(0, 1) - 0.5, ys[i] + rng.uniform(0, 1) - 0.5
                points.append((px, py))
                valid = np.zeros((IMG, IMG), np.float32)
                valid[:h, :w] = 1
                d2 = (XX - px) ** 2 + (YY - py) ** 2
                disks = [(d2 < r * r) * valid for r in RADII]
                targets.append(np.stack([disks[1]] + disks + [valid]).astype(np.float32))
        emb = sam.image_encoder(torch.stack(imgs))
        coords = torch.tensor(points, dtype=torch.float32)[:, None, :]
        labels = torch.ones(len(points), 1, dtype=torch.int)
        sparse, dense = sam.prompt_encoder(points=(coords, labels), boxes=None, masks=None)
        lows, ious = [], []
        for b in range(len(imgs)):
            # All four outputs (single-mask output 0, multimask 1-3).
            lo, io = sam.mask_decoder.predict_masks(
                image_embeddings=emb[b : b + 1],
                image_pe=sam.prompt_encoder.get_dense_pe(),
                sparse_prompt_embeddings=sparse[PTS * b : PTS * (b + 1)],
                dense_prompt_embeddings=dense[PTS * b : PTS * (b + 1)],
            )
            lows.append(lo)
            ious.append(io)
        low = torch.cat(lows)  # (P, 4, 64, 64)
        iou_pred = torch.cat(ious)
        logits = low
        tg = F.avg_pool2d(torch.as_tensor(np.stack(targets)), 4)
        # Hard low-resolution targets (a low-res pixel is in when most of it
        # is) make sharp mask edges; CAP_W penalises logits beyond ±CAP so
        # that far from an edge they level off instead of growing with the
        # distance (f32 noise grows with the logits' magnitude).
        t, valid = (tg[:, :4] > 0.5).float(), (tg[:, 4:] > 0.5).float()
        # Class-balanced BCE (positives weighted by the negative/positive
        # ratio, so "all background" is no minimum), per output, plus IoU MSE.
        pos = (t * valid).sum((2, 3), keepdim=True)
        neg = ((1 - t) * valid).sum((2, 3), keepdim=True)
        wgt = (t * (neg / pos.clamp(min=1)) + (1 - t)) * valid
        ce = F.binary_cross_entropy_with_logits(logits, t, reduction="none")
        ce = (ce * wgt).sum((2, 3)) / wgt.sum((2, 3))
        best = ce.mean()
        cap = (F.relu(logits.abs() - CAP) ** 2).mean()
        # Regression of every valid low-res logit to ±CAP: steps, not ramps,
        # at mask edges (BCE alone barely pulls edge pixels past ±3).
        reg = (((logits - CAP * (2 * t - 1)) / CAP) ** 2 * wgt).sum((2, 3)) / wgt.sum((2, 3))
        with torch.no_grad():
            hard = (logits > 0).float() * valid
            inter = (hard * t).sum((2, 3))
            union = ((hard + t) > 0).float().sum((2, 3))
            actual = inter / union.clamp(min=1)
        loss = best + REG_W * reg.mean() + CAP_W * cap + F.mse_loss(iou_pred, actual)
        opt.zero_grad()
        loss.backward()
        opt.step()
        if step % 50 == 0 or step == steps - 1:
            print(f"step {step} loss {loss.item():.4f} ce {best.item():.4f} max|logit| {logits.abs().max().item():.1f} iou {actual.max(1).values.mean().item():.3f} ({time.time() - t0:.0f}s)", flush=True)
    sam.eval()


def calibrate(sam):
    """One exact weight edit after training so that the generator's default
    thresholds (pred_iou 0.88, stability 0.95) keep tens of masks: the
    hypernetwork outputs ×1.5 (mask logits ×1.5: same binary masks, sharper
    edges, so stability scores rise). Training regressed the logits to ±CAP,
    so they stay below ~25 in magnitude; the f32 noise of the reference itself
    (against a float64 run) is then ~5e-5 on the low-res logits."""
    with torch.no_grad():
        for name, p in sam.mask_decoder.named_parameters():
            if name.startswith("output_hypernetworks_mlps.") and ".layers.2." in name:
                p.mul_(1.5)


def randomise_mask_path(sam):
    """Training never sees a mask input, so `mask_downscaling` keeps its
    initial weights, with identity LayerNorm2d; give those norms random
    affine parameters (own seeded generator) so the parity test sees them."""
    gen = torch.Generator().manual_seed(3)
    with torch.no_grad():
        for i in (1, 4):
            norm = sam.prompt_encoder.mask_downscaling[i]
            norm.weight.copy_(1.0 + 0.1 * torch.randn(norm.weight.shape, generator=gen))
            norm.bias.copy_(0.1 * torch.randn(norm.bias.shape, generator=gen))


def round_to_f16(sam):
    """Rounds every saved tensor (parameters and buffers such as the prompt
    encoder's Gaussian matrix) to the nearest float16 value, kept in f32, so
    the checkpoints can be stored as F16 without changing the model: the
    reference outputs are computed in f32 on these exact values."""
    with torch.no_grad():
        for name, t in sam.state_dict(keep_vars=True).items():
            if name not in ("pixel_mean", "pixel_std"):
                t.copy_(t.half().float())


# ---------------------------------------------------------------- fixtures

def net_fixture(sam, rng, hf):
    """Preprocessing, embedding and decoder outputs. Sizes are kept small:
    full-resolution logits only for cases p1, p3 and m0, one low-res plane
    per prompt of the batch."""
    out = {}
    img, _ = scene(rng, 48, 120, 6)  # upscaled to 102 x 256
    big, _ = scene(rng, 40, 300, 6)  # downscaled to 34 x 256
    out["image"] = torch.as_tensor(img)
    out["big_image"] = torch.as_tensor(big)
    pred = SamPredictor(sam)
    out["big_resized"] = torch.as_tensor(pred.transform.apply_image(big))
    out["resized"] = torch.as_tensor(pred.transform.apply_image(img))
    pred.set_image(img)
    out["embedding"] = pred.get_image_embedding()
    x = torch.as_tensor(pred.transform.apply_image(img)).permute(2, 0, 1)[None].contiguous()
    out["hf_embedding"] = hf.get_image_embeddings(sam.preprocess(x))
    cases = {
        "p0": dict(point_coords=np.array([[60.0, 20.0]]), point_labels=np.array([1]), multimask_output=True),
        "p1": dict(point_coords=np.array([[30.5, 35.25], [90.0, 10.0]]), point_labels=np.array([1, 0]), multimask_output=False),
        "p2": dict(box=np.array([10.0, 8.0, 80.0, 40.0]), multimask_output=True),
        "p3": dict(point_coords=np.array([[50.0, 25.0]]), point_labels=np.array([1]), box=np.array([20.0, 10.0, 100.0, 44.0]), multimask_output=False),
        # Mask inputs (the iterative-refinement use): the best low-res logits
        # of an earlier case, with a new point / with a box.
        "m0": dict(point_coords=np.array([[60.0, 20.0], [75.0, 30.0]]), point_labels=np.array([1, 1]), mask_from="p0", multimask_output=False),
        "m1": dict(box=np.array([10.0, 8.0, 80.0, 40.0]), mask_from="p2", multimask_output=False),
    }
    meta = {}
    for k, kw in cases.items():
        kw = dict(kw)
        src = kw.pop("mask_from", None)
        if src is not None:
            best = int(torch.argmax(out[f"{src}_iou"]))
            kw["mask_input"] = out[f"{src}_low"][best : best + 1].numpy()
        masks, iou, low = pred.predict(return_logits=True, **kw)
        if k in ("p1", "p3", "m0"):
            out[f"{k}_logits"] = torch.as_tensor(masks)
        out[f"{k}_iou"] = torch.as_tensor(iou)
        out[f"{k}_low"] = torch.as_tensor(low)
        meta[k] = {kk: (v.tolist() if isinstance(v, np.ndarray) else v) for kk, v in kw.items() if kk != "mask_input"}
        if src is not None:
            meta[k]["mask_input"] = f"{src}_low[{best}]"
    # A batch of single-point prompts as the automatic generator sends them (f64 coords).
    pts = np.array([[5.0, 5.0], [60.0, 25.0], [110.0, 40.0], [20.0, 35.0], [100.0, 10.0], [64.3, 12.7]])
    tp = pred.transform.apply_coords(pts, pred.original_size)
    ip = torch.as_tensor(tp)
    lbl = torch.ones(len(pts), dtype=torch.int)
    masks, iou, low = pred.predict_torch(ip[:, None, :], lbl[:, None], multimask_output=True, return_logits=True)
    out["batch_points"] = torch.as_tensor(pts)
    out["batch_iou"] = iou
    # One plane per prompt: output i % 3 of prompt i.
    out["batch_low"] = torch.stack([low[i, i % 3] for i in range(len(pts))])
    out["batch_stability"] = (masks > 1.0).sum((-1, -2)).float() / (masks > -1.0).sum((-1, -2)).float()
    save_file({k: v.contiguous() for k, v in out.items()}, f"{OUT}/net.safetensors")
    return meta


def amg_fixture(sam, rng):
    images = {}
    img_a, _ = scene(rng, 144, 192, 10)
    img_b, _ = scene(rng, 180, 150, 8)
    images["a"] = img_a
    images["b"] = img_b
    configs = {
        "default": dict(points_per_side=8),
        "relaxed": dict(points_per_side=4, pred_iou_thresh=0.6, stability_score_thresh=0.8),
        "crops": dict(points_per_side=4, crop_n_layers=1, crop_n_points_downscale_factor=2),
        "crops_relaxed_small": dict(
            points_per_side=4,
            crop_n_layers=1,
            pred_iou_thresh=0.6,
            stability_score_thresh=0.8,
            min_mask_region_area=40,
            points_per_batch=5,
        ),
    }
    # Stability scores count logits beyond ±1; one within f32 noise of a cut
    # could flip between implementations. Count the candidates' logits close
    # to the cuts (the fixture is robust when there are none within 1e-5).
    import segment_anything.automatic_mask_generator as amg_mod

    near = {1e-5: 0, 1e-4: 0}
    plain = amg_mod.calculate_stability_score

    def counting(masks, threshold, offset):
        for d in near:
            near[d] += int(((masks - (threshold + offset)).abs() < d).sum() + ((masks - (threshold - offset)).abs() < d).sum())
        return plain(masks, threshold, offset)

    amg_mod.calculate_stability_score = counting
    cases = []
    for iname, img in images.items():
        for cname, kw in configs.items():
            gen = SamAutomaticMaskGenerator(sam, output_mode="coco_rle", **kw)
            before = dict(near)
            try:
                anns = gen.generate(img)
            except IndexError:  # upstream fails on crops when no crop yields a mask
                anns = []
            print(
                f"image {iname} config {cname}: {len(anns)} masks; candidate logits within 1e-5 / 1e-4 of ±1: "
                f"{near[1e-5] - before[1e-5]} / {near[1e-4] - before[1e-4]}",
                flush=True,
            )
            cases.append(
                {
                    "image": iname,
                    "config_name": cname,
                    "config": kw,
                    "masks": [
                        {
                            "counts": a["segmentation"]["counts"],
                            "size": a["segmentation"]["size"],
                            "area": int(a["area"]),
                            "bbox": [float(v) for v in a["bbox"]],
                            "predicted_iou": float(a["predicted_iou"]),
                            "stability_score": float(a["stability_score"]),
                            "point_coords": [[float(v) for v in p] for p in a["point_coords"]],
                            "crop_box": [float(v) for v in a["crop_box"]],
                        }
                        for a in anns
                    ],
                }
            )
    amg_mod.calculate_stability_score = plain
    save_file({k: torch.as_tensor(v) for k, v in images.items()}, f"{OUT}/amg_images.safetensors")
    return cases, {str(d): n for d, n in near.items()}


# transformers' SAM naming, transcribed from its conversion script
# (convert_sam_to_hf.py): ordered substring replacements, then the
# hypernetwork MLP layers. `SamModel.load_state_dict(strict=True)` checks
# that the result is exactly transformers' own key set.
HF_REPLACEMENTS = [
    ("iou_prediction_head.layers.0", "iou_prediction_head.proj_in"),
    ("iou_prediction_head.layers.1", "iou_prediction_head.layers.0"),
    ("iou_prediction_head.layers.2", "iou_prediction_head.proj_out"),
    ("mask_decoder.output_upscaling.0", "mask_decoder.upscale_conv1"),
    ("mask_decoder.output_upscaling.1", "mask_decoder.upscale_layer_norm"),
    ("mask_decoder.output_upscaling.3", "mask_decoder.upscale_conv2"),
    ("mask_downscaling.0", "mask_embed.conv1"),
    ("mask_downscaling.1", "mask_embed.layer_norm1"),
    ("mask_downscaling.3", "mask_embed.conv2"),
    ("mask_downscaling.4", "mask_embed.layer_norm2"),
    ("mask_downscaling.6", "mask_embed.conv3"),
    ("point_embeddings", "point_embed"),
    ("pe_layer.positional_encoding_gaussian_matrix", "shared_embedding.positional_embedding"),
    ("image_encoder", "vision_encoder"),
    ("neck.0", "neck.conv1"),
    ("neck.1", "neck.layer_norm1"),
    ("neck.2", "neck.conv2"),
    ("neck.3", "neck.layer_norm2"),
    ("patch_embed.proj", "patch_embed.projection"),
    (".norm", ".layer_norm"),
    ("blocks", "layers"),
]


def hf_fixture(sam):
    """The same weights as a transformers `SamModel` checkpoint, plus the
    image embedding transformers computes from the Meta preprocessing."""
    import re

    # tools/parity/kernels.py would shadow the `kernels` package transformers imports.
    here = os.path.dirname(os.path.abspath(__file__))
    sys.path[:] = [p for p in sys.path if os.path.abspath(p or ".") != here]
    from transformers import SamConfig, SamMaskDecoderConfig, SamModel, SamPromptEncoderConfig, SamVisionConfig

    vc = SamVisionConfig(
        hidden_size=64, num_hidden_layers=2, num_attention_heads=4, image_size=IMG, patch_size=PATCH,
        output_channels=DIM, window_size=5, global_attn_indexes=[1], mlp_dim=256, num_pos_feats=DIM // 2,
    )
    pc = SamPromptEncoderConfig(hidden_size=DIM, image_size=IMG, patch_size=PATCH, mask_input_channels=16)
    mc = SamMaskDecoderConfig(hidden_size=DIM, mlp_dim=256, num_attention_heads=4, iou_head_hidden_dim=64)
    hf = SamModel(SamConfig(vision_config=vc, prompt_encoder_config=pc, mask_decoder_config=mc)).eval()
    sd = {}
    for k, v in sam.state_dict().items():
        if k in ("pixel_mean", "pixel_std"):
            continue
        for a, b in HF_REPLACEMENTS:
            k = k.replace(a, b)
        mt = re.match(r".*output_hypernetworks_mlps\.(\d+)\.layers\.(\d+).*", k)
        if mt:
            k = k.replace(f"layers.{mt.group(2)}", {"0": "proj_in", "1": "layers.0", "2": "proj_out"}[mt.group(2)])
        sd[k] = v
    sd["shared_image_embedding.positional_embedding"] = sd["prompt_encoder.shared_embedding.positional_embedding"]
    hf.load_state_dict(sd, strict=True)
    # The weights are float16-exact (see round_to_f16), so F16 storage is lossless.
    state = {k: v.detach().half().contiguous() for k, v in hf.state_dict().items()}
    save_file(state, f"{OUT}/tiny_sam_hf.safetensors")
    return hf


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=800)
    ap.add_argument("--reuse", action="store_true", help="load tests/fixtures/sam/tiny_sam.safetensors instead of training")
    args = ap.parse_args()
    # One thread: deterministic and, on a shared 2-core machine, faster than two.
    torch.set_num_threads(1)
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    os.makedirs(OUT, exist_ok=True)
    sam = build()
    if args.reuse:
        sam.load_state_dict(load_file(f"{OUT}/tiny_sam.safetensors"), strict=False)
        sam.eval()
    else:
        train(sam, args.steps, rng)
        calibrate(sam)
        randomise_mask_path(sam)
        round_to_f16(sam)
        sd = {k: v.detach().half().contiguous() for k, v in sam.state_dict().items() if k not in ("pixel_mean", "pixel_std")}
        save_file(sd, f"{OUT}/tiny_sam.safetensors")
    with torch.no_grad():
        hf = hf_fixture(sam)
        meta = net_fixture(sam, np.random.default_rng(1), hf)
        cases, near = amg_fixture(sam, np.random.default_rng(2))
    with open(f"{OUT}/amg.json", "w") as f:
        json.dump(
            {
                "generator": "tools/parity/sam.py --steps %d (calibrated, see calibrate())" % args.steps,
                "segment_anything": "1.0",
                "net_prompts": meta,
                "candidate_logits_near_stability_cuts": near,
                "cases": cases,
            },
            f,
        )
    print("wrote", OUT)


if __name__ == "__main__":
    sys.exit(main())
