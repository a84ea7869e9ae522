"""Benchmark (not a test): tog-affcorrs vs UCL-AffCorrs (the reference code,
imported from a checkout) with the same random full-size DINO ViT-S/8 and
the same 341x256 reference / target images, alternating ours and the
reference pair by pair after a warm-up.

Rows: `dino` (one stride-4 forward to block 11: the reference hooks the
keys; ours also returns the CLS attention row), `descriptors` (log-binning),
`kmeans` (target 80 fg + 80 bg every 8th, part 10 clusters), `crf` (10
mean-field iterations at 341x256), `whole` (AffCorrs_V1 as os_tog calls it:
set_source, generate_source_clusters, set_target with saliency,
generate_target_clusters, find_part_correspondences — the reference also
extracts layer-9 descriptors, its default). Prints the median per-pair ratio
and its spread, both medians, peak RSS of both processes after the run, load
average and the threads.

Usage (tools/bench/affcorrs_vs_reference.sh builds the server and calls this):
  python tools/bench/affcorrs_vs_reference.py SERVER --affcorrs-src DIR --dino-src DIR [--threads 2] [--pairs 5] [--whole-pairs 5]
"""
import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np
import torch
from PIL import Image
from safetensors.torch import save_file


sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_server import cpu_model, loadavg  # noqa: E402


def images(d):
    rng = np.random.default_rng(4)

    def scene(shift):
        img = rng.integers(100, 130, (256, 341, 3)).astype(np.uint8)
        ys, xs = np.mgrid[0:256, 0:341]
        handle = (abs(ys - 128) < 20) & (xs > 60 + shift) & (xs < 200 + shift)
        head = (abs(ys - 128) < 50) & (xs >= 200 + shift) & (xs < 260 + shift)
        img[handle] = [200, 40, 40]
        img[head] = [60, 60, 200]
        return Image.fromarray(img), head

    (s, part), (t, _) = scene(0), scene(20)
    paths = [os.path.join(d, n) for n in ("src.png", "tgt.png", "part.png")]
    s.save(paths[0])
    t.save(paths[1])
    Image.fromarray((part * 255).astype(np.uint8)).save(paths[2])
    return paths, s, t, part


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("server")
    ap.add_argument("--affcorrs-src", required=True)
    ap.add_argument("--dino-src", required=True)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--pairs", type=int, default=5)
    ap.add_argument("--whole-pairs", type=int, default=5)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    Image.ANTIALIAS = Image.LANCZOS  # removed in Pillow 10; AffCorrs calls it
    torch.Tensor.cuda = lambda self, *x, **k: self  # AffCorrs' k-means moves to CUDA
    sys.path.insert(0, a.dino_src)
    sys.path.insert(0, a.affcorrs_src)
    from vision_transformer import vit_small
    import models.aff_corrs as ac
    from models.clustering import get_K_means_v2
    from models.crf import CRF
    from models.extractor import ViTExtractor
    from pytorch_metric_learning import distances

    torch.manual_seed(0)
    vit = vit_small(patch_size=8).eval()
    tmp = tempfile.mkdtemp()
    wpath = os.path.join(tmp, "dino.safetensors")
    save_file({k: v.contiguous() for k, v in vit.state_dict().items()}, wpath)
    (src_p, tgt_p, part_p), src, tgt, part = images(tmp)
    env = dict(os.environ, RAYON_NUM_THREADS=str(a.threads))
    ours = subprocess.Popen([a.server, wpath, src_p, tgt_p, part_p], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, text=True, env=env)

    def ask(cmd):
        ours.stdin.write(cmd + "\n")
        ours.stdin.flush()
        line = ours.stdout.readline()
        if not line:
            raise SystemExit(f"server died on {cmd!r}")
        return json.loads(line)

    ext = ViTExtractor("dino_vits8", 4, model=vit, device="cpu")
    m = ac.AffCorrs_V1.__new__(ac.AffCorrs_V1)
    m.args = {"model_type": "dino_vits8", "stride": 4, "load_size": 256, "layer": 11, "facet": "key",
              "bin": True, "elbow": 0.975, "low_res_saliency_maps": False}
    m.device, m.model, m.d_fn, m.use_L9_corrs = "cpu", ext, distances.CosineSimilarity(), True
    with torch.no_grad():
        m.set_source(src, [part])
        m.generate_source_clusters()
        m.set_target(tgt)
    batch = m.tgt_img_batch
    nps = m.tgt_num_patches
    sal = m.tgt_saliency_mask
    desc = m.tgt_descs.numpy().reshape(nps[0], nps[1], -1)
    fg, bg = desc[sal], desc[~sal]
    sdesc = m.src_descs.numpy().reshape(m.src_num_patches[0], m.src_num_patches[1], -1)
    from skimage.transform import resize
    prt = sdesc[resize(m.src_query_parts[0], m.src_num_patches).astype(bool)]
    unary = np.stack([np.where(np.arange(nps[1])[None, :] > nps[1] // 2, 0.1, 0.0) * np.ones(nps),
                      np.full(nps, 0.0625)], axis=-1).astype(np.float32)

    def r_dino():
        ext._extract_features(batch, [11], "key")

    keys = None

    def r_desc():
        nonlocal keys
        if keys is None:
            keys = ext._extract_features(batch, [11], "key")[0][:, :, 1:, :]
        ext._log_bin(keys)

    def r_kmeans():
        for x, k, si in ((fg, 80, 1), (bg, 80, 8), (prt, 10, 1)):
            get_K_means_v2([x[None, None]], si, 0.975, [k])

    def r_crf():
        CRF(m.tgt_img_resized, unary, nps, None, ext.load_size)

    def r_whole():
        m.set_source(src, [part])
        m.generate_source_clusters()
        m.set_target(tgt)
        m.generate_target_clusters()
        m.find_part_correspondences()

    cases = [("dino", r_dino, a.pairs), ("descriptors", r_desc, a.pairs), ("kmeans", r_kmeans, a.pairs),
             ("crf", r_crf, a.pairs), ("whole", r_whole, a.whole_pairs)]
    info = ask("info")
    if min(a.pairs, a.whole_pairs) < 5:
        print(f"note: {min(a.pairs, a.whole_pairs)} pairs; the project's standard is at least 5", file=sys.stderr)
    print(f"cpu: {cpu_model()} ({os.cpu_count()} cores); tog simd path: {info['simd']}, threads: tog "
          f"{info['threads']}, reference {torch.get_num_threads()}")
    print(f"threads {a.threads}, torch {torch.__version__}; target grid {nps}, fg {len(fg)} patches; "
          f"load average at start {' '.join(loadavg())}", flush=True)
    rows = []
    devnull = open(os.devnull, "w")
    with torch.no_grad():
        for name, fn, pairs in cases:
            ask(name)  # warm-up, both sides
            stdout, sys.stdout = sys.stdout, devnull  # the reference prints per k-means call
            try:
                fn()
            finally:
                sys.stdout = stdout
            to, tr, ratio = [], [], []
            for _ in range(pairs):
                o = ask(name)["s"]
                sys.stdout = devnull
                try:
                    s = time.perf_counter()
                    fn()
                    r = time.perf_counter() - s
                finally:
                    sys.stdout = stdout
                to.append(o), tr.append(r), ratio.append(o / r)
            rows.append((name, statistics.median(to), statistics.median(tr), statistics.median(ratio),
                         min(ratio), max(ratio), " ".join(loadavg())))
            print(json.dumps({"case": name, "tog_s": rows[-1][1], "ref_s": rows[-1][2], "ratio": rows[-1][3],
                              "ratio_min": rows[-1][4], "ratio_max": rows[-1][5], "load": rows[-1][6]}),
                  flush=True)
    mem = ask("mem")["peak_rss_mib"]
    ours.stdin.write("quit\n")
    ours.stdin.flush()
    ours.wait()
    print(f"\n{'case':<13}{'tog med s':>10}{'ref med s':>11}{'ratio med':>10}{'min..max':>16}  load")
    for n, o, r, q, lo, hi, ld in rows:
        print(f"{n:<13}{o:>10.3f}{r:>11.3f}{q:>10.3f}{lo:>8.3f}-{hi:<7.3f}  {ld}")
    print(f"peak RSS: tog {mem:.0f} MiB, reference {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MiB "
          f"(whole process, all rows); ratio = tog / reference; load average at end {' '.join(loadavg())}")


if __name__ == "__main__":
    main()
