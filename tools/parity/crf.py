"""Writes the dense-CRF fixtures of tog-affcorrs under tests/fixtures/crf/.

    .venv/bin/python tools/parity/crf.py          # from the repository root
    .venv/bin/python tools/parity/crf.py --bench  # time pydensecrf at 256x341

Needs numpy, pillow, safetensors and pydensecrf2 1.1 (built from its sdist:
`pip install cython==0.29.36` then `pip install --no-build-isolation
pydensecrf2==1.1`; its C++ core is Krähenbühl's densecrf as in
lucasb-eyer/pydensecrf).

Three images (95x79 has N % 4 != 0, which the SSE lattice pads), each with a 2-label unary shaped as AffCorrs builds it in
`models/aff_corrs.py::find_part_correspondences`: label 0 gets the part score
S_fg of the patch (nearest-upsampled from the stride-4 patch grid), label 1
the constant 0.0625, both passed to `setUnaryEnergy` as *energies*. The CRF
is `models/crf.py::CRF`: Gaussian sxy=(3,3) compat 40, bilateral sxy=5
srgb=13 compat 25, DIAG_KERNEL, NORMALIZE_SYMMETRIC, 10 iterations.

Per image `<name>.safetensors` holds
  image  u8  (H, W, 3)
  unary  f32 (2, H, W)   the energies passed to setUnaryEnergy
  q      f32 (2, H, W)   Q after inference(10) with both kernels
  q1_gauss f32 (H, W)    Q[1] after inference(1), Gaussian kernel only
  q1_bilateral f32 (H, W) Q[1] after inference(1), bilateral kernel only
and `<name>.png` / `<name>_mask.png` the image and argmax(Q) (for eyes).
"""
import pathlib

import numpy as np
import pydensecrf.densecrf as dcrf
from PIL import Image
from safetensors.numpy import save_file

ROOT = pathlib.Path(__file__).resolve().parent.parent.parent
OUT = ROOT / "tests" / "fixtures" / "crf"
SEED = 11
NOT_PART = 0.0625  # 0.5 * N_Kq / N_Kt = 0.5 * 10 / 80, AffCorrs's I2


def shapes_image(rng, w, h):
    """Flat-coloured ellipse and rectangle on a gradient, with pixel noise."""
    y, x = np.mgrid[0:h, 0:w].astype(np.float32)
    img = np.zeros((h, w, 3), np.float32)
    img[..., 0] = 40 + 80 * x / w
    img[..., 1] = 60 + 40 * y / h
    img[..., 2] = 90
    ell = ((x - 0.38 * w) / (0.25 * w)) ** 2 + ((y - 0.5 * h) / (0.3 * h)) ** 2 < 1
    rect = (x > 0.6 * w) & (x < 0.9 * w) & (y > 0.2 * h) & (y < 0.7 * h)
    img[ell] = (200, 60, 50)
    img[rect] = (60, 190, 80)
    img += rng.normal(0, 12, img.shape)
    return np.clip(img, 0, 255).astype(np.uint8), ell


def texture_image(rng, w, h):
    """Photo-like: smooth shading, textured blobs, a thin bright edge, noise."""
    y, x = np.mgrid[0:h, 0:w].astype(np.float32)
    img = np.zeros((h, w, 3), np.float32)
    for c in range(3):
        a, b, p = rng.uniform(-1, 1, 3)
        img[..., c] = 120 + 50 * np.sin(a * x / 11 + b * y / 17 + p)
        img[..., c] += 25 * np.sin(x / 2.3 + c) * np.sin(y / 3.1)  # fine texture
    obj = np.zeros((h, w), bool)
    for _ in range(5):
        cx, cy, r = rng.uniform(0, w), rng.uniform(0, h), rng.uniform(6, min(w, h) / 3)
        col = rng.uniform(0, 255, 3)
        m = ((x - cx) ** 2 + (y - cy) ** 2) < r * r
        img[m] = 0.35 * img[m] + 0.65 * col
        obj |= m
    img[:, int(w * 0.55):int(w * 0.55) + 2] = 245
    img += rng.normal(0, 8, img.shape)
    return np.clip(img, 0, 255).astype(np.uint8), obj


def affcorrs_unary(rng, region, w, h):
    """S_fg on the stride-4 patch grid (nh = 1 + (H - 8) / 4), nearest-upsampled.

    Patches mostly inside `region` score 0.05..0.4, others 0 (background) or a
    small value (foreground that is not the part), as AffCorrs's map has them.
    """
    nh, nw = 1 + (h - 8) // 4, 1 + (w - 8) // 4
    # torch.nn.Upsample(size=(h, w)) nearest: src = floor(dst * in / out)
    ys = np.minimum((np.arange(h) * (nh / h)).astype(np.int64), nh - 1)
    xs = np.minimum((np.arange(w) * (nw / w)).astype(np.int64), nw - 1)
    cov = np.zeros((nh, nw), np.float32)
    for i in range(nh):
        for j in range(nw):
            cov[i, j] = region[ys == i][:, xs == j].mean() if (ys == i).any() and (xs == j).any() else 0
    s = np.where(cov > 0.5, rng.uniform(0.05, 0.4, cov.shape), 0.0)
    s = np.where((cov > 0.1) & (cov <= 0.5), rng.uniform(0.0, 0.12, cov.shape), s)
    s = np.where(rng.uniform(size=cov.shape) < 0.04, rng.uniform(0.0, 0.2, cov.shape), s)  # stray matches
    s = s.astype(np.float32)
    i1 = s[ys][:, xs]
    i2 = np.full((h, w), NOT_PART, np.float32)
    return np.stack([i1, i2], 0).astype(np.float32)


def crf(image, unary, n_iter, gauss=True, bilateral=True):
    """AffCorrs's models/crf.py::CRF, minus the upsampling (done by the caller)."""
    h, w = image.shape[:2]
    d = dcrf.DenseCRF2D(w, h, unary.shape[0])
    d.setUnaryEnergy(np.ascontiguousarray(unary.reshape(unary.shape[0], -1)))
    if gauss:
        d.addPairwiseGaussian(sxy=(3, 3), compat=40, kernel=dcrf.DIAG_KERNEL,
                              normalization=dcrf.NORMALIZE_SYMMETRIC)
    if bilateral:
        d.addPairwiseBilateral(sxy=5, srgb=13, rgbim=np.ascontiguousarray(image), compat=25,
                               kernel=dcrf.DIAG_KERNEL, normalization=dcrf.NORMALIZE_SYMMETRIC)
    # inference returns an F-ordered (M, N) view of the Eigen matrix: copy to C order
    # before saving (safetensors writes the raw buffer).
    return np.ascontiguousarray(np.array(d.inference(n_iter), np.float32).reshape(unary.shape[0], h, w))


def bench_scene(w, h):
    """The scene of `examples/crf_bench.rs` (same formulas, float32)."""
    y, x = np.mgrid[0:h, 0:w]
    xf, yf = x.astype(np.float32), y.astype(np.float32)
    inside = (xf - np.float32(0.45 * w)) ** 2 + (yf - np.float32(0.5 * h)) ** 2 < np.float32(0.3 * h) ** 2
    noise = ((x * 7919 + y * 104729) % 23).astype(np.float32)
    img = np.where(inside[..., None],
                   np.stack([180 + noise, 70 + np.sin(xf * np.float32(0.1)) * 20, np.full_like(xf, 60)], -1),
                   np.stack([60 + yf * np.float32(0.3), 110 + noise, 150 + np.cos(yf * np.float32(0.05)) * 30], -1))
    img = np.clip(img, 0, 255).astype(np.uint8)
    unary = np.full((2, h, w), NOT_PART, np.float32)
    unary[0] = np.where(inside, 0.05 + 0.01 * noise, 0.004 * noise)
    return img, unary


def bench(w=341, h=256, runs=7):
    import time
    img, unary = bench_scene(w, h)
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        q = crf(img, unary, 10)
        times.append(time.perf_counter() - t0)
    print(f"pydensecrf {w}x{h}, 2 labels, 10 iterations (single-threaded C++): "
          f"{1e3 * sorted(times)[runs // 2]:.1f} ms median of {runs}; part pixels {int((q[1] > 0.5).sum())}")


def main():
    OUT.mkdir(parents=True, exist_ok=True)
    rng = np.random.RandomState(SEED)
    cases = [
        ("shapes_64x48", *shapes_image(rng, 64, 48)),
        ("shapes_95x79", *shapes_image(rng, 95, 79)),
        ("texture_128x96", *texture_image(rng, 128, 96)),
    ]
    # A dark corner near feature 0 (x=y=0, rgb≈0): with N % 4 != 0 the SSE
    # lattice's zero-feature padding adds vertices there that relay the blur.
    cases[1][1][:8, :8] = rng.randint(0, 26, (8, 8, 3)).astype(np.uint8)
    for name, image, region in cases:
        h, w = image.shape[:2]
        unary = affcorrs_unary(rng, region, w, h)
        q = crf(image, unary, 10)
        q1g = crf(image, unary, 1, bilateral=False)[1]
        q1b = crf(image, unary, 1, gauss=False)[1]
        save_file({k: np.ascontiguousarray(v) for k, v in
                   {"image": image, "unary": unary, "q": q, "q1_gauss": q1g, "q1_bilateral": q1b}.items()},
                  str(OUT / f"{name}.safetensors"))
        Image.fromarray(image).save(OUT / f"{name}.png")
        Image.fromarray((np.argmax(q, 0) * 255).astype(np.uint8)).save(OUT / f"{name}_mask.png")
        print(f"{name}: {w}x{h}, part pixels {int((np.argmax(q, 0) == 1).sum())}, "
              f"unary part pixels {int((unary[0] > unary[1]).sum())}")


if __name__ == "__main__":
    import sys
    if "--bench" in sys.argv:
        bench()
    else:
        main()
