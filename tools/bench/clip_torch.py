"""PyTorch/transformers side of tools/bench/clip_vs_torch.sh: full-size CLIP
ViT-B/32 with random weights, medians in seconds as JSON lines."""
import json
import os
import sys
import time

import torch

# tools/parity/kernels.py must not shadow the `kernels` package transformers imports.
sys.path = [p for p in sys.path if "tools/" not in os.path.abspath(p or ".")]
from transformers import CLIPConfig, CLIPModel  # noqa: E402


def median_time(fn, runs):
    fn()
    ts = []
    for _ in range(runs):
        s = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - s)
    return sorted(ts)[len(ts) // 2], min(ts)


def main():
    threads = int(os.environ.get("BENCH_THREADS", "2"))
    runs = int(os.environ.get("BENCH_RUNS", "10"))
    torch.set_num_threads(threads)
    torch.manual_seed(0)
    model = CLIPModel(CLIPConfig()).eval()  # the defaults are ViT-B/32
    with torch.inference_mode():
        for batch in (1, 32):
            px = torch.randn(batch, 3, 224, 224)
            r = runs if batch == 1 else max(3, -(-runs // 3))
            s, m = median_time(lambda: model.get_image_features(pixel_values=px), r)
            print(json.dumps({"impl": "torch", "case": f"image_b{batch}", "threads": threads,
                              "median_s": round(s, 5), "min_s": round(m, 5)}))
        for n in (77, 8):
            ids = torch.tensor([[49406] + [320 + 7 * i for i in range(1, n - 1)] + [49407]])
            s, m = median_time(lambda: model.get_text_features(input_ids=ids), runs)
            print(json.dumps({"impl": "torch", "case": f"text_b1_len{n}", "threads": threads,
                              "median_s": round(s, 5), "min_s": round(m, 5)}))
    print(json.dumps({"impl": "torch", "version": torch.__version__, "mkldnn": torch.backends.mkldnn.is_available()}))


def table(ours_path, theirs_path):
    rows = [json.loads(l) for p in (ours_path, theirs_path) for l in open(p) if l.strip()]
    tog = {r["case"]: r for r in rows if r.get("impl") == "tog" and "case" in r}
    pt = {r["case"]: r for r in rows if r.get("impl") == "torch" and "case" in r}
    print(f"{'case':<16}{'tog med':>9}{'torch med':>10}{'ratio':>7}{'tog min':>9}{'torch min':>10}{'ratio':>7}")
    for c, t in tog.items():
        p = pt.get(c)
        if p is None:
            continue
        print(f"{c:<16}{t['median_s']:>9.4f}{p['median_s']:>10.4f}{t['median_s'] / p['median_s']:>7.2f}"
              f"{t['min_s']:>9.4f}{p['min_s']:>10.4f}{t['min_s'] / p['min_s']:>7.2f}")
    print("ratio = tog / torch (< 1: tog is faster); load average:", open("/proc/loadavg").read().split()[:3])


if __name__ == "__main__":
    if len(sys.argv) == 4 and sys.argv[1] == "--table":
        table(sys.argv[2], sys.argv[3])
    else:
        main()
