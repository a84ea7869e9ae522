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
    return sorted(ts)[len(ts) // 2]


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
            s = median_time(lambda: model.get_image_features(pixel_values=px), r)
            print(json.dumps({"impl": "torch", "case": f"image_b{batch}", "threads": threads, "median_s": round(s, 5)}))
        for n in (77, 8):
            ids = torch.tensor([[49406] + [320 + 7 * i for i in range(1, n - 1)] + [49407]])
            s = median_time(lambda: model.get_text_features(input_ids=ids), runs)
            print(json.dumps({"impl": "torch", "case": f"text_b1_len{n}", "threads": threads, "median_s": round(s, 5)}))
    print(json.dumps({"impl": "torch", "version": torch.__version__, "mkldnn": torch.backends.mkldnn.is_available()}))


def table(ours_path, theirs_path):
    rows = [json.loads(l) for p in (ours_path, theirs_path) for l in open(p) if l.strip()]
    tog = {r["case"]: r["median_s"] for r in rows if r.get("impl") == "tog" and "case" in r}
    pt = {r["case"]: r["median_s"] for r in rows if r.get("impl") == "torch" and "case" in r}
    print(f"{'case':<16}{'tog (s)':>10}{'torch (s)':>11}{'tog/torch':>11}")
    for c, t in tog.items():
        p = pt.get(c, float("nan"))
        print(f"{c:<16}{t:>10.4f}{p:>11.4f}{t / p:>11.2f}")


if __name__ == "__main__":
    if len(sys.argv) == 4 and sys.argv[1] == "--table":
        table(sys.argv[2], sys.argv[3])
    else:
        main()
