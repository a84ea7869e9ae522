"""Benchmark (not a test): tog-clip vs PyTorch transformers on full-size CLIP
ViT-B/32 with random weights, same thread count, alternating A B A B after a
warm-up.

The Rust side is a server (models/clip/examples/clip_bench.rs) that runs one
case per stdin line, so every pair (ours, then torch's) runs back to back on
the same machine state. For each case it prints the per-pair ratio's median
and min–max, both sides' medians and the load average; the header gives the
CPU model and our SIMD path.

Usage: python tools/bench/clip_torch.py BENCH_BINARY [--threads 2] [--pairs 9] [--cases ...]
(tools/bench/clip_vs_torch.sh builds the binary and calls this).
"""
import argparse
import importlib.util
import json
import os
import sys
import time

import torch

# tools/parity/kernels.py must not shadow the `kernels` package transformers imports.
sys.path = [p for p in sys.path if "tools/" not in os.path.abspath(p or ".")]
from transformers import CLIPConfig, CLIPModel  # noqa: E402

CASES = ["image_b1", "image_b32", "text_b1_len77", "text_b1_len8"]


_BENCH = importlib.util.spec_from_file_location(
    "bench_server", os.path.join(os.path.dirname(os.path.abspath(__file__)), "bench_server.py"))
bench_server = importlib.util.module_from_spec(_BENCH)
_BENCH.loader.exec_module(bench_server)
cpu_model = bench_server.cpu_model


def loadavg():
    return " ".join(bench_server.loadavg())


def token_ids(n):
    return torch.tensor([[49406] + [320 + 7 * i for i in range(1, n - 1)] + [49407]])


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("binary")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--pairs", type=int, default=9)
    ap.add_argument("--cases", default=",".join(CASES))
    a = ap.parse_args()
    if a.pairs < 5:
        print(f"note: {a.pairs} pairs; the issue's standard is at least 5", file=sys.stderr)
    torch.set_num_threads(a.threads)
    torch.manual_seed(0)
    model = CLIPModel(CLIPConfig()).eval()  # the defaults are ViT-B/32
    inputs = {
        "image_b1": lambda: model.get_image_features(pixel_values=px1),
        "image_b32": lambda: model.get_image_features(pixel_values=px32),
        "text_b1_len77": lambda: model.get_text_features(input_ids=ids77),
        "text_b1_len8": lambda: model.get_text_features(input_ids=ids8),
    }
    px1, px32 = torch.randn(1, 3, 224, 224), torch.randn(32, 3, 224, 224)
    ids77, ids8 = token_ids(77), token_ids(8)
    ours = bench_server.Server([a.binary], a.threads)
    info = ours.ask("info")
    print(f"cpu: {cpu_model()} ({os.cpu_count()} cores); tog simd path: {info['simd']}; threads: tog "
          f"{info['threads']}, torch {torch.get_num_threads()} (torch {torch.__version__}, mkldnn "
          f"{torch.backends.mkldnn.is_available()})")
    print(f"load average at start: {loadavg()}")
    rows = []
    with torch.inference_mode():
        for case in a.cases.split(","):
            if case not in inputs:
                raise SystemExit(f"unknown case {case!r} (known: {', '.join(CASES)})")
            fn = inputs[case]

            def torch_once():
                s = time.perf_counter()
                fn()
                return time.perf_counter() - s

            row = bench_server.paired(ours, case, torch_once, a.pairs)
            row["torch_median_s"] = row.pop("ref_median_s")
            rows.append(row)
            print(json.dumps(rows[-1]), flush=True)
    ours.close()
    print()
    print(f"{'case':<16}{'tog med s':>10}{'torch med s':>12}{'ratio med':>10}{'min..max':>15}  load")
    for r in rows:
        print(f"{r['case']:<16}{r['tog_median_s']:>10.4f}{r['torch_median_s']:>12.4f}{r['ratio_median']:>10.3f}"
              f"{r['ratio_min']:>8.3f}-{r['ratio_max']:<6.3f}  {r['load']}")
    print(f"ratio = tog / torch per pair (< 1: tog is faster); {a.pairs} pairs after one warm-up each; "
          f"load average at end: {loadavg()}")


if __name__ == "__main__":
    main()
