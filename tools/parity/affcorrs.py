"""Generate AffCorrs algorithm fixtures under tests/fixtures/affcorrs/.

Runs the reference code itself: UCL-AffCorrs' `ViTExtractor._log_bin`
(models/extractor.py of RPL-CS-UCL/UCL-AffCorrs, imported from a checkout
given with --affcorrs-src, default $AFFCORRS_SRC) and
fast_pytorch_kmeans.KMeans(mode='cosine', max_iter=300) — AffCorrs'
clustering — started from given centroids so the result is deterministic.

  /work/venv/bin/python tools/parity/affcorrs.py --affcorrs-src PATH/TO/UCL-AffCorrs

Writes descriptor_kmeans.safetensors:
  facet (heads=3, tokens=5*7, head_dim=4), desc (35, 12) head-interleaved,
  binned (35, 17*12) = _log_bin(facet) on a 5x7 grid;
  cls_attn (6, 35), saliency (35,) = CLS-row mean over heads [0,2,4,5], min-max
  normalised (extract_saliency_maps' formula);
  km_x (240, 16) L2-normalised rows in 6 noisy directions, km_init (6, 16),
  km_centroids (6, 16) L2-normalised final centroids, km_labels (240,) int64
  (predict with the final centroids), and the same for an init with a
  duplicated row (km2_*: one cluster ends empty -> zero centroid);
  lanczos_src (90, 120, 3) uint8 and PIL LANCZOS resizes of it to 77x58
  (lanczos_down) and 341x256 (lanczos_up).
"""
import argparse
import os
import sys
import types

import numpy as np
import torch
from safetensors.torch import save_file

OUT = "tests/fixtures/affcorrs"


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--affcorrs-src", default=os.environ.get("AFFCORRS_SRC"))
    a = ap.parse_args()
    if not a.affcorrs_src:
        raise SystemExit("give --affcorrs-src PATH (a checkout of RPL-CS-UCL/UCL-AffCorrs)")
    sys.path.insert(0, os.path.join(a.affcorrs_src, "models"))
    from extractor import ViTExtractor  # the reference module, unmodified
    from fast_pytorch_kmeans import KMeans

    torch.manual_seed(11)
    heads, nh, nw, hd = 3, 5, 7, 4
    facet = torch.randn(1, heads, nh * nw, hd)
    desc = facet.permute(0, 2, 3, 1).flatten(start_dim=-2, end_dim=-1)[0]
    fake = types.SimpleNamespace(num_patches=(nh, nw), device="cpu")
    binned = ViTExtractor._log_bin(fake, facet)[0, 0]

    cls_attn = torch.softmax(torch.randn(6, nh * nw) * 2, dim=-1)
    m = cls_attn[[0, 2, 4, 5]].mean(dim=0)
    saliency = (m - m.min()) / (m.max() - m.min())

    g = torch.Generator().manual_seed(3)
    dirs = torch.nn.functional.normalize(torch.randn(6, 16, generator=g), dim=-1)
    x = dirs.repeat_interleave(40, dim=0) + 0.35 * torch.randn(240, 16, generator=g)
    x = torch.nn.functional.normalize(x, dim=-1)
    out = {"facet": facet[0].contiguous(), "desc": desc.contiguous(), "binned": binned.contiguous(),
           "cls_attn": cls_attn, "saliency": saliency, "km_x": x}
    for tag, rows in (("km", [0, 41, 85, 130, 170, 215]), ("km2", [0, 0, 85, 130, 170, 215])):
        init = x[rows].clone()
        km = KMeans(n_clusters=6, mode="cosine", max_iter=300)
        km.fit_predict(x, centroids=init.clone())
        labels = km.predict(x)
        cents = torch.nn.functional.normalize(km.centroids, dim=-1)
        out[f"{tag}_init"] = init
        out[f"{tag}_centroids"] = cents.contiguous()
        out[f"{tag}_labels"] = labels.to(torch.int64)
    # AffCorrs loads images at 256 short side with PIL's LANCZOS (ANTIALIAS): a
    # photo-like random image down- and up-sampled.
    from PIL import Image
    rng = np.random.default_rng(5)
    base = rng.integers(0, 256, (9, 12, 3), dtype=np.uint8)
    img = Image.fromarray(base).resize((120, 90), Image.BILINEAR)
    arr = np.asarray(img).astype(np.int16) + rng.integers(-20, 21, (90, 120, 3))
    img = Image.fromarray(np.clip(arr, 0, 255).astype(np.uint8))
    out["lanczos_src"] = torch.from_numpy(np.asarray(img).copy())
    out["lanczos_down"] = torch.from_numpy(np.asarray(img.resize((77, 58), Image.LANCZOS)).copy())
    out["lanczos_up"] = torch.from_numpy(np.asarray(img.resize((341, 256), Image.LANCZOS)).copy())
    os.makedirs(OUT, exist_ok=True)
    save_file(out, os.path.join(OUT, "descriptor_kmeans.safetensors"))
    print({k: tuple(v.shape) for k, v in out.items()})


if __name__ == "__main__":
    main()
