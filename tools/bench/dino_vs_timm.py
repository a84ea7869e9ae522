"""Benchmark (not a test): tog-affcorrs' DINO ViT-S/8 vs timm's
VisionTransformer (fused scaled-dot-product attention), full-size, random
weights, same thread count, alternating A B A B after a warm-up.

timm's randomly initialised state dict and the input images are written to
a temporary directory and loaded by the Rust server
(models/affcorrs/examples/dino_bench.rs), so both sides run the same weights
on the same pixels; the stride-8 224² outputs are compared before timing.
Cases: `s8_224` (forward_features, 224², stride 8: the model's own),
`s4_256x344` (forward_features at stride 4 on 256×344, the AffCorrs regime;
timm's PatchEmbed needs W divisible by 8, hence 344 rather than 341).
At stride 4 the two interpolate the position embedding differently (timm's
`resample_abs_pos_embed` vs DINO's `interpolate_pos_encoding`), so only the
time is compared there.

Usage: python tools/bench/dino_vs_timm.py BENCH_BINARY [--threads 2] [--pairs 7] [--cases ...]
(tools/bench/dino_vs_timm.sh builds the binary and calls this).
"""
import argparse
import json
import os
import resource
import sys
import tempfile
import time

import torch
import timm.models.vision_transformer as tv
from safetensors.torch import load_file, save_file

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_server import Server, cpu_model, loadavg, paired  # noqa: E402

CASES = ["s8_224", "s4_256x344"]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("binary")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--pairs", type=int, default=7)
    ap.add_argument("--cases", default=",".join(CASES))
    a = ap.parse_args()
    if a.pairs < 5:
        print(f"note: {a.pairs} pairs; the project's standard is at least 5", file=sys.stderr)
    torch.set_num_threads(a.threads)
    torch.manual_seed(0)
    # vit_small_patch8_224.dino: 384 wide, 12 blocks, 6 heads, qkv bias, LayerNorm eps 1e-6.
    model = tv.VisionTransformer(img_size=224, patch_size=8, embed_dim=384, depth=12, num_heads=6,
                                 num_classes=0, dynamic_img_size=True).eval()
    # Random init leaves cls_token / pos_embed near zero; spread them so the check means something.
    with torch.no_grad():
        model.cls_token.normal_(0, 0.5)
        model.pos_embed.normal_(0, 0.5)
    x224, x344 = torch.randn(1, 3, 224, 224), torch.randn(1, 3, 256, 344)
    tmp = tempfile.mkdtemp(prefix="dino_bench_")
    weights, inputs = os.path.join(tmp, "weights.safetensors"), os.path.join(tmp, "inputs.safetensors")
    save_file({k: v.contiguous() for k, v in model.state_dict().items()}, weights)
    save_file({"x224": x224, "x344": x344}, inputs)
    ours = Server([a.binary, weights, inputs], a.threads)
    info = ours.ask("info")
    print(f"cpu: {cpu_model()} ({os.cpu_count()} cores); tog simd path: {info['simd']}; threads: tog "
          f"{info['threads']}, torch {torch.get_num_threads()} (torch {torch.__version__}, timm fused attention "
          f"{model.blocks[0].attn.fused_attn})")
    print(f"load average at start: {' '.join(loadavg())}")

    def s4():
        model.patch_embed.proj.stride = (4, 4)
        try:
            return model.forward_features(x344)
        finally:
            model.patch_embed.proj.stride = (8, 8)

    fns = {"s8_224": lambda: model.forward_features(x224), "s4_256x344": s4}
    rows = []
    with torch.inference_mode():
        dump = os.path.join(tmp, "out.safetensors")
        ours.ask(f"dump s8_224 {dump}")
        diff = (load_file(dump)["out"] - fns["s8_224"]()).abs().max().item()
        print(f"s8_224 outputs, max |tog - timm| = {diff:.2e} (same weights, same pixels)")
        for case in a.cases.split(","):
            if case not in fns:
                raise SystemExit(f"unknown case {case!r} (known: {', '.join(CASES)})")
            fn = fns[case]

            def ref_once():
                s = time.perf_counter()
                fn()
                return time.perf_counter() - s

            row = paired(ours, case, ref_once, a.pairs)
            row["tog_peak_rss_mib"] = ours.ask("mem")["peak_rss_mib"]
            row["timm_peak_rss_mib"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
            rows.append(row)
            print(json.dumps(row), flush=True)
    ours.close()
    for f in (weights, inputs, dump):
        if os.path.exists(f):
            os.remove(f)
    os.rmdir(tmp)
    print()
    print(f"{'case':<12}{'tog med s':>10}{'timm med s':>11}{'ratio med':>10}{'min..max':>15}"
          f"{'tog MiB':>9}{'timm MiB':>9}  load")
    for r in rows:
        print(f"{r['case']:<12}{r['tog_median_s']:>10.4f}{r['ref_median_s']:>11.4f}{r['ratio_median']:>10.3f}"
              f"{r['ratio_min']:>8.3f}-{r['ratio_max']:<6.3f}{r['tog_peak_rss_mib']:>9.0f}"
              f"{r['timm_peak_rss_mib']:>9.0f}  {r['load']}")
    print(f"ratio = tog / timm per pair (< 1: tog is faster); {a.pairs} pairs after one warm-up each; "
          f"load average at end: {' '.join(loadavg())}")


if __name__ == "__main__":
    main()
