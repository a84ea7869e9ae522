"""Benchmark (not a test): tog-resnet vs torchvision, full-size ResNet-50 with
random weights, same thread count, alternating A B A B after a warm-up.

The Rust side is a server (models/resnet/examples/resnet_bench.rs) that runs
one case per stdin line, so every pair (ours, then torch's) runs back to back
on the same machine state. For each case it prints the per-pair ratio's
median and spread, both sides' medians, the load average, our SIMD path and
peak RSS of both processes after the case (cases run from small to large,
so the peak belongs to the largest case so far).

Usage: python tools/bench/resnet_vs_torch.py BENCH_BINARY [--threads 2] [--pairs 9]
(tools/bench/resnet_vs_torch.sh builds the binary and calls this).
"""
import argparse
import json
import os
import resource
import sys
import time

import torch
import torchvision

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_server import Server, cpu_model, loadavg, paired  # noqa: E402

CASES = [("b1_224", 1, 224, 224), ("b1_256", 1, 256, 256), ("b16_256", 16, 256, 256),
         ("pyramid_800x1088", 1, 800, 1088)]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("binary")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--pairs", type=int, default=9)
    ap.add_argument("--cases", default=",".join(c[0] for c in CASES))
    a = ap.parse_args()
    if a.pairs < 5:
        print(f"note: {a.pairs} pairs; the issue's standard is at least 5", file=sys.stderr)
    torch.set_num_threads(a.threads)
    torch.manual_seed(0)
    net = torchvision.models.resnet50().eval()
    body = torch.nn.Sequential(net.conv1, net.bn1, net.relu, net.maxpool)
    stages = [net.layer1, net.layer2, net.layer3, net.layer4]

    def pyramid(x):
        h = body(x)
        out = []
        for s in stages:
            h = s(h)
            out.append(h)
        return out

    def pooled(x):
        return torch.flatten(net.avgpool(pyramid(x)[-1]), 1)

    ours = Server([a.binary], a.threads)
    info = ours.ask("info")
    print(f"tog simd path: {info['simd']}, threads: tog {info['threads']}, torch {torch.get_num_threads()} "
          f"(torch {torch.__version__}, mkldnn {torch.backends.mkldnn.is_available()})")
    print(f"cpu: {cpu_model()} ({os.cpu_count()} cores); load average at start: {loadavg()}")
    wanted = a.cases.split(",")
    rows = []
    with torch.inference_mode():
        for case, n, h, w in CASES:
            if case not in wanted:
                continue
            x = torch.randn(n, 3, h, w)
            fn = pyramid if case.startswith("pyramid") else pooled

            def torch_once():
                s = time.perf_counter()
                fn(x)
                return time.perf_counter() - s

            row = paired(ours, case, torch_once, a.pairs)
            row["torch_median_s"] = row.pop("ref_median_s")
            row["tog_peak_rss_mib"] = ours.ask("mem")["peak_rss_mib"]
            row["torch_peak_rss_mib"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
            rows.append(row)
            print(json.dumps(rows[-1]), flush=True)
    ours.close()
    print()
    print(f"{'case':<18}{'tog med s':>10}{'torch med s':>12}{'ratio med':>10}{'IQR':>14}{'min..max':>14}"
          f"{'tog MiB':>9}{'torch MiB':>10}  load")
    for r in rows:
        print(f"{r['case']:<18}{r['tog_median_s']:>10.4f}{r['torch_median_s']:>12.4f}{r['ratio_median']:>10.3f}"
              f"{r['ratio_q1']:>7.3f}-{r['ratio_q3']:<6.3f}{r['ratio_min']:>7.3f}-{r['ratio_max']:<6.3f}"
              f"{r['tog_peak_rss_mib']:>9.0f}{r['torch_peak_rss_mib']:>10.0f}  {r['load']}")
    print(f"ratio = tog / torch per pair (< 1: tog is faster); {a.pairs} pairs after one warm-up each; "
          f"load average at end: {' '.join(loadavg())}")


if __name__ == "__main__":
    main()
