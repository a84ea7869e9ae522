"""Generate AffCorrs algorithm fixtures under tests/fixtures/affcorrs/.

Runs the reference code itself: UCL-AffCorrs' `ViTExtractor._log_bin`
(models/extractor.py of RPL-CS-UCL/UCL-AffCorrs, imported from a checkout
given with --affcorrs-src, default $AFFCORRS_SRC) and
fast_pytorch_kmeans.KMeans(mode='cosine', max_iter=300) — AffCorrs'
clustering — started from given centroids so the result is deterministic.

  .venv/bin/python tools/parity/affcorrs.py --affcorrs-src PATH/TO/UCL-AffCorrs

Writes descriptor_kmeans.safetensors:
  facet (heads=3, tokens=5*7, head_dim=4), desc (35, 12) head-interleaved,
  binned (35, 17*12) = _log_bin(facet) on a 5x7 grid;
  cls_attn (6, 35), saliency (35,) = CLS-row mean over heads [0,2,4,5], min-max
  normalized (extract_saliency_maps' formula);
  km_x (240, 16) L2-normalized rows in 6 noisy directions, km_init (6, 16),
  km_centroids (6, 16) L2-normalized final centroids, km_labels (240,) int64
  (predict with the final centroids), and the same for an init with a
  duplicated row (km2_*: one cluster ends empty -> zero centroid);
  lanczos_src (90, 120, 3) uint8 and PIL LANCZOS resizes of it to 77x58
  (lanczos_down) and 341x256 (lanczos_up).

and matching.safetensors (see `matching`): AffCorrs_V1's clustering and
part scores on synthetic descriptors (source 12x14, target 20x22, dim 24, two
parts, N_Kq 4, N_Kt 12, N_Kt_bg 6; needs scikit-image,
pytorch-metric-learning, faiss-cpu, opencv and matplotlib for the module's
imports).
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
    ap.add_argument("--dino-src", default=os.environ.get("DINO_SRC"),
                    help="a checkout of facebookresearch/dino (for the whole-pipeline fixture)")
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
    matching(a.affcorrs_src)
    if a.dino_src:
        whole(a.affcorrs_src, a.dino_src)


def matching(src):
    """AffCorrs_V1's clustering and part matching on given descriptors.

    The model object is made without its ViT (descriptors, grids and masks are
    set directly), its k-means start from the first k rows (fast_pytorch_kmeans
    is called with centroids=X[:k]), `.cuda()` is a no-op on this CPU machine,
    and the CRF call is replaced by one that records its unary input: the
    fixture holds the reference's patch-level score and constant maps.
    """
    sys.path.insert(0, src)
    import fast_pytorch_kmeans
    torch.Tensor.cuda = lambda self, *a, **k: self
    orig = fast_pytorch_kmeans.KMeans.fit_predict

    def first_rows(self, X, centroids=None):
        return orig(self, X, centroids=X[: self.n_clusters].clone() if centroids is None else centroids)

    fast_pytorch_kmeans.KMeans.fit_predict = first_rows
    import models.aff_corrs as ac
    from pytorch_metric_learning import distances

    captured = []

    def fake_crf(img, unary, nps, parts, load_size):
        captured.append(np.array(unary, dtype=np.float32))
        return np.zeros(nps, dtype=np.int64)

    real_crf, ac.CRF = ac.CRF, fake_crf
    torch.manual_seed(21)
    dim, (sh, sw), (th, tw) = 24, (12, 14), (20, 22)
    protos = torch.nn.functional.normalize(torch.randn(5, dim), dim=-1)

    def grid(h, w, layout):
        d = protos[layout.flatten()] + 0.3 * torch.randn(h * w, dim)
        return d

    ys, xs = np.mgrid[0:sh, 0:sw]
    src_layout = np.where(xs < 7, 1, 2) * ((ys > 2) & (ys < 10)) + 0  # part 1 left, part 2 right, 0 bg
    ys, xs = np.mgrid[0:th, 0:tw]
    obj = (ys > 3) & (ys < 17) & (xs > 2) & (xs < 19)
    tgt_layout = np.where(xs < 11, 2, 1) * obj + np.where(obj, 0, 3 + (ys % 2))  # mirrored parts, 2 bg kinds
    src = grid(sh, sw, src_layout)
    tgt = grid(th, tw, tgt_layout)
    parts = [src_layout == 1, src_layout == 2]
    m = ac.AffCorrs_V1.__new__(ac.AffCorrs_V1)
    m.args = {"elbow": 0.975}
    m.d_fn = distances.CosineSimilarity()
    m.src_descs = src[None, None]
    m.src_num_patches = (sh, sw)
    m.src_query_parts = parts
    m.tgt_descs = tgt[None, None]
    m.tgt_num_patches = (th, tw)
    m.tgt_saliency_mask = obj
    m.tgt_img_batch = torch.zeros(1, 3, th, tw)
    m.tgt_img_resized = None
    m.tgt_load_size = (th, tw)
    m.generate_source_clusters(N_Kq=4)
    m.generate_target_clusters(N_Kt=12, N_Kt_bg=6)
    m.find_part_correspondences()
    ac.CRF = real_crf
    out = {
        "src": src, "tgt": tgt,
        "parts": torch.from_numpy(np.stack(parts).astype(np.uint8)),
        "fg": torch.from_numpy(obj.astype(np.uint8)),
        "assignment": m.K_target_mapped.to(torch.int64).reshape(-1),
        "score": torch.from_numpy(np.stack([c[..., 0] for c in captured])),
        "not_part": torch.from_numpy(np.stack([c[..., 1] for c in captured])),
    }
    save_file({k: v.contiguous() for k, v in out.items()}, os.path.join(OUT, "matching.safetensors"))
    print({k: tuple(v.shape) for k, v in out.items()})



def whole(src, dino_src, out_dir=OUT):
    """The whole AffCorrs_V1 call as os_tog makes it (low_res_saliency_maps False)
    on a tiny random DINO ViT (DINO's own VisionTransformer: patch 8, width 48,
    12 blocks so block 11 and the saliency heads 0, 2, 4, 5 exist, 6 heads,
    MLP 96), stride 4, load size 128, N_Kq 5, N_Kt 20, N_Kt_bg 10, target foreground from its mask, k-means
    from the first k rows, pydensecrf for the CRF. Three reference/target
    pairs: two synthetic, one from scikit-image's `coffee` photo (CC0).
    Writes whole/{dino.safetensors, pair_<i>_{src,tgt}.png, pair_<i>_{part,tgt_mask}.png}
    and whole/expected.safetensors (part_<i>: the reference's part mask at the
    target's load size, uint8)."""
    import functools
    from PIL import Image
    # AffCorrs resizes with Image.ANTIALIAS, which Pillow 10 removed; it was LANCZOS.
    Image.ANTIALIAS = Image.LANCZOS
    sys.path.insert(0, dino_src)
    from vision_transformer import VisionTransformer
    import models.aff_corrs as ac
    from models.extractor import ViTExtractor
    from pytorch_metric_learning import distances
    import skimage.data

    torch.manual_seed(31)
    vit = VisionTransformer(patch_size=8, embed_dim=48, depth=12, num_heads=6, mlp_ratio=2.0, qkv_bias=True,
                            norm_layer=functools.partial(torch.nn.LayerNorm, eps=1e-6))
    with torch.no_grad():
        for name, p in vit.named_parameters():
            if "norm" in name and name.endswith("weight"):
                p.copy_(1.0 + 0.2 * torch.randn_like(p))
            elif name.endswith("bias"):
                p.copy_(0.05 * torch.randn_like(p))
            elif name in ("pos_embed", "cls_token"):
                p.copy_(0.5 * torch.randn_like(p))
            else:
                p.copy_(torch.randn_like(p) / (p.shape[-1] ** 0.5 if p.ndim == 2 else 8.0))
            p.copy_(p.half().float())  # stored as f16: both sides use these exact values
    vit.eval()
    d = os.path.join(out_dir, "whole")
    os.makedirs(d, exist_ok=True)
    save_file({k: v.half().contiguous() for k, v in vit.state_dict().items()}, os.path.join(d, "dino.safetensors"))
    import json
    with open(os.path.join(d, "config.json"), "w") as f:  # tog-affcorrs' DinoConfig fields
        json.dump({"embed_dim": 48, "depth": 12, "num_heads": 6, "patch_size": 8, "mlp_dim": 96,
                   "pos_grid": 28, "in_chans": 3, "layer_norm_eps": 1e-6}, f, indent=1)

    ext = ViTExtractor("dino_vits8", 4, model=vit, device="cpu")
    m = ac.AffCorrs_V1.__new__(ac.AffCorrs_V1)
    m.args = {"model_type": "dino_vits8", "stride": 4, "load_size": 128, "layer": 11, "facet": "key",
              "bin": True, "elbow": 0.975, "low_res_saliency_maps": False}
    m.device = "cpu"
    m.model = ext
    m.d_fn = distances.CosineSimilarity()
    m.use_L9_corrs = False

    rng = np.random.default_rng(8)

    def synthetic(w, h, shift, flip):
        img = rng.integers(90, 140, (h, w, 3)).astype(np.uint8)
        ys, xs = np.mgrid[0:h, 0:w]
        handle = (abs(ys - h // 2) < h // 10) & (xs > w // 5 + shift) & (xs < w // 2 + shift)
        head = (abs(ys - h // 2) < h // 4) & (xs >= w // 2 + shift) & (xs < 3 * w // 4 + shift)
        if flip:
            handle, head = handle[:, ::-1], head[:, ::-1]
        img[handle] = [200, 40, 40]
        img[head] = [60, 60, 200]
        img = np.clip(img.astype(np.int16) + rng.integers(-15, 16, img.shape), 0, 255).astype(np.uint8)
        return Image.fromarray(img), head, handle | head

    coffee = skimage.data.coffee()  # 400x600
    c_src = Image.fromarray(coffee[20:300, 60:400])
    c_tgt = Image.fromarray(coffee[80:380, 200:560])
    yy, xx = np.mgrid[0:280, 0:340]
    cup = ((yy - 150) / 95.0) ** 2 + ((xx - 185) / 130.0) ** 2 < 1.0
    yy, xx = np.mgrid[0:300, 0:360]
    cup_t = ((yy - 95) / 80.0) ** 2 + ((xx - 120) / 110.0) ** 2 < 1.0
    pairs = [synthetic(160, 128, 0, False)[:2] + synthetic(150, 140, 8, True)[::2],
             synthetic(136, 120, -6, False)[:2] + synthetic(170, 130, 4, False)[::2],
             (c_src, cup, c_tgt, cup_t)]
    exp = {}
    for i, (s_img, s_part, t_img, t_mask) in enumerate(pairs):
        s_img.save(os.path.join(d, f"pair_{i}_src.png"))
        t_img.save(os.path.join(d, f"pair_{i}_tgt.png"))
        Image.fromarray((s_part * 255).astype(np.uint8)).save(os.path.join(d, f"pair_{i}_part.png"))
        Image.fromarray((t_mask * 255).astype(np.uint8)).save(os.path.join(d, f"pair_{i}_tgt_mask.png"))
        m.set_source(s_img, [s_part])
        m.generate_source_clusters(N_Kq=5)
        # The target's foreground from its mask (set_target's tgt_mask): a random
        # tiny DINO's saliency can leave too few patches for the clusters.
        m.set_target(t_img, t_mask)
        m.generate_target_clusters(N_Kt=20, N_Kt_bg=10)
        segm = m.find_part_correspondences()
        exp[f"part_{i}"] = torch.from_numpy(segm[0].astype(np.uint8))
        exp[f"saliency_{i}"] = torch.from_numpy(np.asarray(m.tgt_saliency_mask).astype(np.uint8))
        print(i, "part pixels", int(segm[0].sum()), "of", segm[0].size, "fg patches", int(np.asarray(m.tgt_saliency_mask).sum()))
    save_file({k: v.contiguous() for k, v in exp.items()}, os.path.join(d, "expected.safetensors"))


if __name__ == "__main__":
    main()
