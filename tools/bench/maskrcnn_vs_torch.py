"""Benchmark (not a test): tog-maskrcnn vs torchvision's maskrcnn_resnet50_fpn,
full size, the same random weights on both sides, same thread count,
alternating A B A B after a warm-up, on one 640x480 image (resized to 800x1066,
padded to 800x1088).

torchvision's model is built with weights=None (random init, 91 classes) and
its state dict saved to a temporary safetensors file that the Rust server
(models/maskrcnn/examples/maskrcnn_bench.rs) loads, so both find the same
detections (with torchvision's init the 100-detection cap is reached, so
the mask head runs on 100 RoIs, as on a busy image with a trained model).
Per case: per-pair ratio (tog / torch) median, IQR and range, both medians
per stage, load average, SIMD path, peak RSS of both processes.

Usage: python tools/bench/maskrcnn_vs_torch.py BENCH_BINARY [--threads 2] [--pairs 5]
(tools/bench/maskrcnn_vs_torch.sh builds the binary and calls this).
"""
import argparse
import json
import os
import resource
import statistics
import sys
import tempfile
import time

import numpy as np
import torch
from PIL import Image
from safetensors.torch import save_file
from torchvision.models.detection import maskrcnn_resnet50_fpn

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_server import Server, cpu_model, loadavg  # noqa: E402

STAGES = ["transform", "backbone", "rpn", "box_head", "mask_head", "postprocess"]


def timed_model(model):
    """Hooks that record torchvision's stage times at the boundaries the Rust
    server uses: box_head = box RoIAlign + TwoMLPHead + predictor +
    postprocess_detections; mask_head = mask RoIAlign + mask head + predictor
    + maskrcnn_inference; postprocess = the transform's postprocess (box
    rescaling, mask pasting)."""
    times = {}

    def add(name, dt):
        times[name] = times.get(name, 0.0) + dt

    def hook(name, mod):
        start = {}

        def pre(_m, _i):
            start["t"] = time.perf_counter()

        def post(_m, _i, _o):
            add(name, time.perf_counter() - start["t"])

        mod.register_forward_pre_hook(pre)
        mod.register_forward_hook(post)

    def wrap(name, obj, attr):
        orig = getattr(obj, attr)

        def timed(*a, **kw):
            t = time.perf_counter()
            r = orig(*a, **kw)
            add(name, time.perf_counter() - t)
            return r

        setattr(obj, attr, timed)

    rh = model.roi_heads
    hook("transform", model.transform)
    hook("backbone", model.backbone)
    hook("rpn", model.rpn)
    for m in (rh.box_roi_pool, rh.box_head, rh.box_predictor):
        hook("box_head", m)
    wrap("box_head", rh, "postprocess_detections")
    for m in (rh.mask_roi_pool, rh.mask_head, rh.mask_predictor):
        hook("mask_head", m)
    wrap("postprocess", model.transform, "postprocess")
    return times


def make_image(path):
    rng = np.random.default_rng(0)
    yy, xx = np.mgrid[0:480, 0:640].astype(np.float32)
    img = np.stack([0.5 + 0.4 * np.sin(0.013 * (c + 1) * xx + c) * np.cos(0.011 * (c + 2) * yy) for c in range(3)], -1)
    img += rng.normal(0, 0.03, img.shape)
    Image.fromarray((np.clip(img, 0, 1) * 255).astype(np.uint8)).save(path)
    return torch.from_numpy(np.asarray(Image.open(path).convert("RGB")).copy()).permute(2, 0, 1).float().div(255)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("binary")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--pairs", type=int, default=5)
    a = ap.parse_args()
    if a.pairs < 5:
        print(f"note: {a.pairs} pairs; the issue's standard is at least 5", file=sys.stderr)
    torch.set_num_threads(a.threads)
    tmp = tempfile.mkdtemp(prefix="tog-maskrcnn-bench-")
    image_path = os.path.join(tmp, "image.png")
    x = make_image(image_path)
    print(f"cpu: {cpu_model()} ({os.cpu_count()} cores); torch {torch.__version__}, threads "
          f"{torch.get_num_threads()}, load average at start: {loadavg()}")
    rows = []
    for case in ["random"]:
        torch.manual_seed(0)
        model = maskrcnn_resnet50_fpn(weights=None, weights_backbone=None).eval()
        weights = os.path.join(tmp, f"{case}.safetensors")
        save_file({k: v.contiguous() for k, v in model.state_dict().items()}, weights)
        times = timed_model(model)
        ours = Server([a.binary, weights], a.threads)
        info = ours.ask("info")

        def torch_once():
            t = time.perf_counter()
            with torch.inference_mode():
                out = model([x])[0]
            run = dict(times, whole=time.perf_counter() - t, detections=int(out["boxes"].shape[0]))
            times.clear()
            return run

        ours.ask(f"run {image_path}")
        times.clear()
        torch_once()
        o_runs, t_runs = [], []
        for _ in range(a.pairs):
            o_runs.append(ours.ask(f"run {image_path}"))
            t_runs.append(torch_once())
        ratios = [o["whole"] / t["whole"] for o, t in zip(o_runs, t_runs)]
        q = statistics.quantiles(ratios, n=4) if len(ratios) >= 2 else [ratios[0]] * 3
        med = lambda runs, k: statistics.median(r.get(k, 0.0) for r in runs)  # noqa: E731
        row = {
            "case": case, "simd": info["simd"], "threads": info["threads"],
            "detections": [o_runs[-1]["detections"], t_runs[-1]["detections"]],
            "ratio_median": statistics.median(ratios), "ratio_q1": q[0], "ratio_q3": q[2],
            "ratio_min": min(ratios), "ratio_max": max(ratios),
            "tog": {k: med(o_runs, k) for k in ["whole"] + STAGES},
            "torch": {k: med(t_runs, k) for k in ["whole"] + STAGES},
            "tog_peak_rss_mib": ours.ask("mem")["peak_rss_mib"],
            "torch_peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
            "load": " ".join(loadavg()),
        }
        ours.close()
        rows.append(row)
        print(json.dumps(row), flush=True)
        del model
    print()
    for r in rows:
        print(f"case {r['case']}: detections tog/torch {r['detections']}, SIMD {r['simd']}, threads {r['threads']}")
        print(f"  whole: tog {r['tog']['whole']:.3f} s, torch {r['torch']['whole']:.3f} s, ratio median "
              f"{r['ratio_median']:.3f} (IQR {r['ratio_q1']:.3f}-{r['ratio_q3']:.3f}, range {r['ratio_min']:.3f}-{r['ratio_max']:.3f})")
        print("  stages (median s, tog / torch): " + ", ".join(
            f"{k} {r['tog'][k]:.3f}/{r['torch'][k]:.3f}" for k in STAGES))
        print(f"  peak RSS MiB: tog {r['tog_peak_rss_mib']:.0f}, torch {r['torch_peak_rss_mib']:.0f}; "
              f"load average after the case: {r['load']}")
    print(f"ratio = tog / torch per pair (< 1: tog is faster); {a.pairs} pairs after one warm-up each; "
          f"load average at end: {loadavg()}")


if __name__ == "__main__":
    main()
