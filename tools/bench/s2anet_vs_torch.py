"""Benchmark (not a test): tog-s2anet vs the torch reference of
tools/parity/s2anet.py (mmrotate 0.3.4's S²A-Net ported to torch +
torchvision's deform_conv2d), full size (R50-FPN, 256 channels, 1 class),
the same random weights on both sides, one 640×480 image resized to
1024×768 (padded 1024×768), equal threads, alternating A B A B after a
warm-up.

Stages: `features` (backbone + FPN), `heads` (FAM, AlignConv, ODM; the
reference also runs the FAM's classification branch, as mmrotate does),
`post` (top-k, decode, threshold, rotated NMS), `whole` (uint8 image →
detections, preprocessing included). The reference's rotated NMS is the
parity generator's port of mmcv's loop with shapely's vectorised polygon
IoU (mmcv's compiled op does not install here), so `post` compares against
Python + shapely, not against mmcv's C++.

The weights are written once to a safetensors file (random: kaiming
convolutions, random batch-norm statistics, FPN outputs scaled to unit
std, head outputs calibrated on the image with the ODM classifier bias
`--cls-bias` so a realistic share of locations passes the 0.05 score
threshold); both sides load that file. The detection counts of both sides
are printed per stage as a sanity check.

Usage: python tools/bench/s2anet_vs_torch.py BENCH_BINARY [--threads 2] [--pairs 5]
(tools/bench/s2anet_vs_torch.sh builds the binary and calls this).
"""
import argparse
import importlib.util
import json
import os
import resource
import statistics
import sys
import tempfile
import time

import cv2
import numpy as np
import shapely
import torch
from safetensors.torch import save_file

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_server import Server, cpu_model, loadavg  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
spec = importlib.util.spec_from_file_location("s2anet_ref", os.path.join(HERE, "..", "parity", "s2anet.py"))
ref = importlib.util.module_from_spec(spec)
spec.loader.exec_module(ref)


def polygons(b):
    x, y, w, h, a = [b[:, i].double().numpy() for i in range(5)]
    c, s = np.cos(a), np.sin(a)
    pts = []
    for sx, sy in ((-0.5, -0.5), (0.5, -0.5), (0.5, 0.5), (-0.5, 0.5)):
        px, py = sx * w, sy * h
        pts.append(np.stack([x + c * px - s * py, y + s * px + c * py], -1))
    return shapely.polygons(np.stack(pts, 1))


def nms_rotated_vectorised(dets, scores, iou_thr):
    """mmcv's nms_rotated_cpu loop (suppress at IoU >= thr, by descending score), the IoU of
    each kept box against all later boxes in one shapely call."""
    order = torch.sort(scores, descending=True, stable=True).indices.numpy()
    polys = polygons(dets)[order]
    areas = shapely.area(polys)
    alive = np.ones(len(order), bool)
    keep = []
    for i in range(len(order)):
        if not alive[i]:
            continue
        keep.append(order[i])
        rest = np.nonzero(alive[i + 1:])[0] + i + 1
        if len(rest) == 0:
            break
        inter = shapely.area(shapely.intersection(polys[i], polys[rest]))
        union = areas[i] + areas[rest] - inter
        iou = np.where(union > 0, inter / np.maximum(union, 1e-300), 0.0)
        alive[rest[iou >= iou_thr]] = False
    return torch.tensor(keep, dtype=torch.long)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("binary")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--pairs", type=int, default=5)
    ap.add_argument("--cls-bias", type=float, default=-4.0)
    ap.add_argument("--workdir", default=None)
    a = ap.parse_args()
    if a.pairs < 5:
        print(f"note: {a.pairs} pairs; the issue's standard is at least 5", file=sys.stderr)
    torch.set_num_threads(a.threads)
    torch.manual_seed(0)
    ref.nms_rotated = nms_rotated_vectorised  # multiclass_nms_rotated looks it up at call time
    work = a.workdir or tempfile.mkdtemp(prefix="s2anet-bench-")
    os.makedirs(work, exist_ok=True)

    cfg = ref.full_config()
    model = ref.S2ANet(cfg).eval()
    ref.randomise(model)
    rng = np.random.default_rng(0)
    image = ref.synthetic_image(480, 640, rng)
    resized, x, img_shape, sf = ref.prepare(image, cfg["test_scale"], cfg["pad_divisor"])
    ref.calibrate(model, x)
    with torch.no_grad():
        model.odm_head.odm_cls.bias.fill_(a.cls_bias)
    sd = {k: v.contiguous() for k, v in model.state_dict().items()
          if "num_batches" not in k and not k.endswith("or_conv.indices")}
    wpath, cpath, ipath = (os.path.join(work, n) for n in ("weights.safetensors", "config.json", "image.png"))
    save_file(sd, wpath)
    with open(cpath, "w") as f:
        json.dump(cfg, f)
    cv2.imwrite(ipath, image[:, :, ::-1])

    ours = Server([a.binary, wpath, cpath, ipath], a.threads)
    info = ours.ask("info")
    print(f"tog simd path: {info['simd']}, threads: tog {info['threads']}, torch {torch.get_num_threads()} "
          f"(torch {torch.__version__}); input {info['input']} from {image.shape[1]}x{image.shape[0]}")
    print(f"cpu: {cpu_model()} ({os.cpu_count()} cores); load average at start: {loadavg()}")

    with torch.inference_mode():
        feats = model.backbone_features(x)

        def heads(f):
            rois = model.fam_rois(f)
            # mmrotate's FAM forward also runs the classification branch (unused at test time).
            for lvl in f:
                model.fam_head(lvl)
            out = []
            for x_l, r_l, ac in zip(f, rois, model.align_conv.ac):
                aligned = ac(x_l, r_l)
                cls, reg = model.odm_head(aligned)
                out.append((r_l, aligned, cls, reg))
            return out

        levels = heads(feats)

        def whole():
            _, xx, shape, s = ref.prepare(image, cfg["test_scale"], cfg["pad_divisor"])
            return model.get_bboxes(heads(model.backbone_features(xx)), shape, s)[0]

        cases = {
            "features": lambda: (model.backbone_features(x), None)[1],
            "heads": lambda: (heads(feats), None)[1],
            "post": lambda: len(model.get_bboxes(levels, img_shape, sf)[0]),
            "whole": lambda: len(whole()),
        }
        rows = []
        for case, fn in cases.items():
            def torch_once():
                s = time.perf_counter()
                n = fn()
                return time.perf_counter() - s, n

            ours.ask(case)  # warm-up, both sides
            torch_once()
            t_ours, t_torch, ratios = [], [], []
            n_ours = n_torch = None
            for _ in range(a.pairs):
                o = ours.ask(case)
                t, n_torch = torch_once()
                n_ours = o["detections"]
                t_ours.append(o["s"])
                t_torch.append(t)
                ratios.append(o["s"] / t)
            q = statistics.quantiles(ratios, n=4) if len(ratios) >= 2 else [ratios[0]] * 3
            rows.append({
                "case": case, "tog_median_s": statistics.median(t_ours), "torch_median_s": statistics.median(t_torch),
                "ratio_median": statistics.median(ratios), "ratio_q1": q[0], "ratio_q3": q[2],
                "ratio_min": min(ratios), "ratio_max": max(ratios),
                "detections_tog": n_ours if case in ("post", "whole") else None,
                "detections_torch": n_torch,
                "tog_peak_rss_mib": ours.ask("mem")["peak_rss_mib"],
                "torch_peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
                "loadavg": loadavg(),
            })
            print(json.dumps(rows[-1]), flush=True)
    ours.close()
    print()
    print(f"{'stage':<10}{'tog med s':>10}{'torch med s':>12}{'ratio med':>10}{'IQR':>14}{'min..max':>14}"
          f"{'dets':>11}{'tog MiB':>9}{'torch MiB':>10}")
    for r in rows:
        dets = f"{r['detections_tog']}/{r['detections_torch']}" if r["detections_torch"] is not None else "-"
        print(f"{r['case']:<10}{r['tog_median_s']:>10.3f}{r['torch_median_s']:>12.3f}{r['ratio_median']:>10.3f}"
              f"{r['ratio_q1']:>7.3f}-{r['ratio_q3']:<6.3f}{r['ratio_min']:>7.3f}-{r['ratio_max']:<6.3f}"
              f"{dets:>11}{r['tog_peak_rss_mib']:>9.0f}{r['torch_peak_rss_mib']:>10.0f}")
    print(f"ratio = tog / torch per pair (< 1: tog is faster); {a.pairs} pairs after one warm-up each; "
          f"peak RSS is per process over the run so far; load average at end: {loadavg()}")


if __name__ == "__main__":
    sys.exit(main())
