#!/usr/bin/env python3
"""Benchmark (not a test): tog-sam vs segment-anything (PyTorch CPU), the same
random weights, same thread count, runs alternating pair by pair after a
warm-up (tools/bench/sam_vs_torch.sh sets it up and calls `bench`).

Both sides run as servers answering one command per stdin line with one JSON
line: ours is models/sam/examples/sam_bench.rs, the reference is this file's
`serve`. Commands (the same on both sides, each one timed run): `encoder`
(1×3×1024×1024), `decoder` (64 point prompts on the test image's embedding,
made once untimed), `amgN` / `amgallN` (the generator at N points per side,
encoder included; `all`: pred_iou_thresh 0, every prompt upscaled), `decN` /
`decallN` (the generator on a saved embedding: decoding only).

With --ref-tuned a second reference server runs with our malloc settings
(GLIBC_TUNABLES: the thresholds tog_nn::alloc::reuse_freed_memory() sets), the
like-for-like row: glibc's defaults unmap and re-fault SAM's large buffers.

Per command: the per-pair ratio tog / reference (< 1: tog is faster), its
median and min–max, both sides' medians (and for amgN the decode part alone),
mask counts, the load average; the header gives the CPU model and our SIMD
path; peak RSS of every server at the end.

    python sam_vs_torch.py make-weights MODEL WEIGHTS
    python sam_vs_torch.py embed MODEL WEIGHTS EMB
    python sam_vs_torch.py decparity MODEL WEIGHTS EMB OUT
    python sam_vs_torch.py serve MODEL WEIGHTS EMB [--threads 2]
    python sam_vs_torch.py bench OURS_BINARY MODEL WEIGHTS EMB [--threads 2] [--pairs 5]
                                 [--modes encoder,decoder,amg16,amg32] [--ref-tuned]

MODEL: vit_b, vit_l or vit_h (segment-anything's registry names).
"""
import argparse
import json
import os
import resource
import statistics
import sys
import time

import numpy as np
import torch
from safetensors.torch import load_file, save_file
from segment_anything import SamAutomaticMaskGenerator, SamPredictor, sam_model_registry

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_server import Server, cpu_model, loadavg  # noqa: E402

# What tog_nn::alloc::reuse_freed_memory() sets (mallopt M_MMAP_THRESHOLD and
# M_TRIM_THRESHOLD to 1 GiB), as glibc tunables for the reference's process.
TUNABLES = "glibc.malloc.mmap_threshold=1073741824:glibc.malloc.trim_threshold=1073741824"


def image():
    y, x = np.mgrid[0:480, 0:640]
    return np.stack([(x * 7 + y * 3) % 256, (x * y) % 256, ((x ^ y) * 5) % 256], -1).astype(np.uint8)


def grid_points():
    return np.array([[(i % 8) * 80.0 + 40.0, (i // 8) * 60.0 + 30.0] for i in range(64)])


def load(model, path):
    sam = sam_model_registry[model]()
    sam.load_state_dict(load_file(path), strict=False)
    return sam.eval()


def with_saved_embedding(pred, feats, img):
    """Points `pred` at a saved embedding of `img` instead of encoding it."""
    def cached_set_image(image, image_format="RGB"):
        pred.reset_image()
        pred.original_size = image.shape[:2]
        pred.input_size = tuple(pred.transform.apply_image(image).shape[:2])
        pred.features = feats
        pred.is_image_set = True

    pred.set_image = cached_set_image


class Reference:
    """The reference side of every timed command."""

    def __init__(self, model, weights, emb):
        self.sam = load(model, weights)
        self.img = image()
        self.emb = emb
        self.pred = None  # predictor with the test image set (for `decoder`)
        self.feats = None  # the saved embedding (for `decN`)

    def run(self, cmd):
        if cmd == "encoder":
            x = torch.full((1, 3, 1024, 1024), 0.5)
            t = time.perf_counter()
            self.sam.image_encoder(x)
            return {"mode": cmd, "seconds": time.perf_counter() - t}
        if cmd == "decoder":
            if self.pred is None:
                self.pred = SamPredictor(self.sam)
                self.pred.set_image(self.img)
            p = self.pred
            tp = torch.as_tensor(p.transform.apply_coords(grid_points(), p.original_size))
            t = time.perf_counter()
            p.predict_torch(tp[:, None, :], torch.ones(64, 1, dtype=torch.int), multimask_output=True,
                            return_logits=True)
            return {"mode": cmd, "seconds": time.perf_counter() - t, "prompts": 64}
        if cmd.startswith("dec"):
            n = int(cmd[6:]) if cmd.startswith("decall") else int(cmd[3:])
            kw = {"pred_iou_thresh": 0.0} if cmd.startswith("decall") else {}
            gen = SamAutomaticMaskGenerator(self.sam, points_per_side=n, **kw)
            if self.feats is None:
                self.feats = load_file(self.emb)["embedding"]
            with_saved_embedding(gen.predictor, self.feats, self.img)
            t = time.perf_counter()
            masks = gen.generate(self.img)
            return {"mode": cmd, "decode_seconds": time.perf_counter() - t, "masks": len(masks)}
        if cmd.startswith("amg"):
            n = int(cmd[6:]) if cmd.startswith("amgall") else int(cmd[3:])
            kw = {"pred_iou_thresh": 0.0} if cmd.startswith("amgall") else {}
            gen = SamAutomaticMaskGenerator(self.sam, points_per_side=n, **kw)
            enc = [0.0]
            set_image = gen.predictor.set_image

            def timed_set_image(*a, **k):
                t0 = time.perf_counter()
                set_image(*a, **k)
                enc[0] += time.perf_counter() - t0

            gen.predictor.set_image = timed_set_image
            t = time.perf_counter()
            masks = gen.generate(self.img)
            total = time.perf_counter() - t
            return {"mode": cmd, "seconds": total, "encoder_seconds": enc[0], "decode_seconds": total - enc[0],
                    "masks": len(masks)}
        raise SystemExit(f"unknown command {cmd!r}")


def serve(a):
    torch.set_num_threads(a.threads)
    ref = Reference(a.model, a.weights, a.emb)
    with torch.no_grad():
        for line in sys.stdin:
            cmd = line.strip()
            if not cmd:
                continue
            if cmd == "quit":
                break
            if cmd == "info":
                out = {"impl": "segment-anything", "threads": torch.get_num_threads(), "torch": torch.__version__,
                       "malloc_tuned": os.environ.get("GLIBC_TUNABLES") == TUNABLES}
            elif cmd == "mem":
                out = {"peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0}
            else:
                out = ref.run(cmd)
            print(json.dumps(out), flush=True)


def spread(v):
    return {"median": statistics.median(v), "min": min(v), "max": max(v)}


def bench(a):
    if a.pairs < 5:
        print(f"note: {a.pairs} pairs; the issue's standard is at least 5", file=sys.stderr)
    me = os.path.abspath(__file__)
    ref_argv = [sys.executable, me, "serve", a.model, a.weights, a.emb, "--threads", str(a.threads)]
    sides = {"tog": Server([a.binary, a.model, a.weights, a.emb], a.threads),
             "torch": Server(ref_argv, a.threads)}
    if a.ref_tuned:
        sides["torch-tm"] = Server(ref_argv, a.threads, env={"GLIBC_TUNABLES": TUNABLES})
    info = {k: s.ask("info") for k, s in sides.items()}
    refs = [k for k in sides if k != "tog"]
    print(f"cpu: {cpu_model()} ({os.cpu_count()} cores); tog simd path: {info['tog']['simd']}; model {a.model}; "
          f"threads: tog {info['tog']['threads']}, torch {info['torch']['threads']} (torch {info['torch']['torch']}); "
          f"tog malloc tuned {info['tog']['malloc_tuned']}" +
          (f", torch-tm malloc tuned {info['torch-tm']['malloc_tuned']}" if a.ref_tuned else ""))
    print(f"load average at start: {' '.join(loadavg())}", flush=True)
    rows = []
    for mode in a.modes.split(","):
        key = "decode_seconds" if mode.startswith("dec") and mode != "decoder" else "seconds"
        for s in sides.values():  # warm-up
            s.ask(mode)
        runs = {k: [] for k in sides}
        for _ in range(a.pairs):
            for k, s in sides.items():
                runs[k].append(s.ask(mode))
        row = {"mode": mode, "load": " ".join(loadavg()),
               "masks": {k: v[-1].get("masks") for k, v in runs.items()}}
        parts = [("", key)] + ([(" decode", "decode_seconds")] if mode.startswith("amg") else [])
        for suffix, field in parts:
            for k in sides:
                row[f"{k}{suffix}"] = spread([r[field] for r in runs[k]])
            for ref in refs:
                row[f"tog/{ref}{suffix}"] = spread([o[field] / r[field] for o, r in zip(runs["tog"], runs[ref])])
        rows.append(row)
        print(json.dumps(row), flush=True)
    mem = {k: s.ask("mem")["peak_rss_mib"] for k, s in sides.items()}
    for s in sides.values():
        s.close()
    print()
    head = "| mode | tog med s | " + " | ".join(f"{r} med s | tog / {r}: median (min–max)" for r in refs) + \
           " | masks tog / torch | load |"
    print(head)
    print("|" + " --- |" * (head.count("|") - 1))
    for row in rows:
        names = [("", row["mode"])] + ([(" decode", f"{row['mode']} decode only")] if "tog decode" in row else [])
        for suffix, name in names:
            cells = [name, f"{row[f'tog{suffix}']['median']:.3f}"]
            for r in refs:
                q = row[f"tog/{r}{suffix}"]
                cells += [f"{row[f'{r}{suffix}']['median']:.3f}", f"{q['median']:.3f} ({q['min']:.3f}–{q['max']:.3f})"]
            masks = row["masks"]
            cells += [f"{masks['tog']} / {masks['torch']}" if masks["tog"] is not None else "", row["load"]]
            print("| " + " | ".join(cells) + " |")
    print(f"ratio = tog / reference per pair (< 1: tog is faster); {a.pairs} pairs after one warm-up per mode; "
          f"peak RSS (MiB, whole process): " + ", ".join(f"{k} {v:.0f}" for k, v in mem.items()) +
          f"; load average at end: {' '.join(loadavg())}")


def main():
    if len(sys.argv) < 2:
        sys.exit(__doc__)
    cmd = sys.argv[1]
    if cmd == "make-weights":
        model, path = sys.argv[2], sys.argv[3]
        torch.manual_seed(0)
        sam = sam_model_registry[model]()
        sd = {k: v.contiguous() for k, v in sam.state_dict().items() if k not in ("pixel_mean", "pixel_std")}
        os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
        save_file(sd, path)
    elif cmd == "embed":  # the test image's embedding, for the decN modes
        model, path, emb = sys.argv[2:5]
        torch.set_num_threads(2)
        with torch.no_grad():
            pred = SamPredictor(load(model, path))
            pred.set_image(image())
            save_file({"embedding": pred.get_image_embedding().contiguous()}, emb)
    elif cmd == "decparity":  # 64 prompts' decoder outputs on the saved embedding
        model, path, emb, out = sys.argv[2:6]
        torch.set_num_threads(2)
        with torch.no_grad():
            pred = SamPredictor(load(model, path))
            pred.original_size, pred.input_size = (480, 640), (768, 1024)
            pred.features, pred.is_image_set = load_file(emb)["embedding"], True
            tp = torch.as_tensor(pred.transform.apply_coords(grid_points(), pred.original_size))
            _, iou, low = pred.predict_torch(tp[:, None, :], torch.ones(64, 1, dtype=torch.int), multimask_output=True,
                                             return_logits=True)
            save_file({"iou": iou.contiguous(), "low": low.contiguous()}, out)
    elif cmd in ("serve", "bench"):
        ap = argparse.ArgumentParser(prog=f"sam_vs_torch.py {cmd}")
        if cmd == "bench":
            ap.add_argument("binary")
        ap.add_argument("model")
        ap.add_argument("weights")
        ap.add_argument("emb")
        ap.add_argument("--threads", type=int, default=2)
        if cmd == "bench":
            ap.add_argument("--pairs", type=int, default=5)
            ap.add_argument("--modes", default="encoder,decoder,amg16,amg32")
            ap.add_argument("--ref-tuned", action="store_true")
        a = ap.parse_args(sys.argv[2:])
        (serve if cmd == "serve" else bench)(a)
    else:
        sys.exit(f"unknown command {cmd!r}\n{__doc__}")


if __name__ == "__main__":
    main()
