"""Golden fixtures for the mask half of tog-kernels (bitmask, pairwise, SSF,
rotation, connected components, small-region removal).

Called by tools/parity/kernels.py (``generate(out_dir)``); runnable alone:

    .venv/bin/python tools/parity/kernels_masks.py   # from the repo root

References: numpy for the pairwise matrices and the paper's SSF loop, Pillow
``Image.rotate(..., resample=NEAREST)`` for rotation, OpenCV
``connectedComponentsWithStats`` for components and for segment-anything's
``remove_small_regions`` semantics (re-stated below, not imported: the
segment-anything package is not a dependency).

Masks are stored as row-major run lengths: ``counts`` alternate unset/set
runs, starting with an unset run (possibly 0), summing to ``h * w``.
"""
import json
import pathlib

import cv2
import numpy as np
from PIL import Image

SEED = 20261214


def rle_rows(mask: np.ndarray) -> dict:
    """Row-major alternating run lengths of a 2-D bool array."""
    flat = mask.astype(bool).ravel()
    counts = []
    # positions where the value changes
    change = np.flatnonzero(np.diff(flat.astype(np.int8))) + 1
    bounds = np.concatenate(([0], change, [flat.size]))
    if flat.size and flat[0]:
        counts.append(0)
    counts.extend(int(b - a) for a, b in zip(bounds[:-1], bounds[1:]) if b > a)
    return {"h": int(mask.shape[0]), "w": int(mask.shape[1]), "counts": counts}


def smooth_noise(rng, h, w, k, thresh):
    """Box-filtered uniform noise thresholded: blobby regions with holes."""
    z = rng.random((h + k, w + k))
    c = z.cumsum(0).cumsum(1)
    box = c[k:, k:] - c[:-k, k:] - c[k:, :-k] + c[:-k, :-k]
    return (box / (k * k)) > thresh


def ellipse(h, w, cy, cx, ry, rx):
    yy, xx = np.mgrid[0:h, 0:w]
    return ((yy - cy) / ry) ** 2 + ((xx - cx) / rx) ** 2 <= 1.0


def rect(h, w, y0, x0, y1, x1):
    m = np.zeros((h, w), bool)
    m[max(y0, 0):max(y1, 0), max(x0, 0):max(x1, 0)] = True
    return m


def sam_like_masks(rng, n, h, w):
    """Ellipses and rectangles of SAM-like sizes, some nested or duplicated."""
    out = []
    while len(out) < n:
        kind = rng.integers(0, 6)
        if kind <= 1 or not out:
            ry, rx = rng.uniform(5, h / 4), rng.uniform(5, w / 4)
            m = ellipse(h, w, rng.uniform(0, h), rng.uniform(0, w), ry, rx)
        elif kind == 2:
            y0, x0 = rng.integers(0, h), rng.integers(0, w)
            m = rect(h, w, y0, x0, y0 + rng.integers(3, h // 2), x0 + rng.integers(3, w // 2))
        elif kind == 3:
            # a part of an earlier mask (a subset, ratio 1)
            base = out[rng.integers(0, len(out))]
            m = base & rect(h, w, 0, 0, h, int(rng.integers(1, w)))
        elif kind == 4:
            # an earlier mask grown a little (earlier one is mostly covered)
            base = out[rng.integers(0, len(out))]
            m = base.copy()
            m[:, 1:] |= base[:, :-1]
            m[1:, :] |= m[:-1, :]
            m |= rect(h, w, *sorted(rng.integers(0, h, 2)), *sorted(rng.integers(0, w, 2)))
        else:
            # an exact duplicate
            m = out[rng.integers(0, len(out))].copy()
        out.append(m)
    return out


def gen_pairwise(rng):
    h, w = 75, 150  # width crosses two word boundaries, not a multiple of 64
    masks = sam_like_masks(rng, 18, h, w)
    masks.append(np.zeros((h, w), bool))  # an empty mask
    masks.append(np.ones((h, w), bool))
    stack = np.stack([m.ravel() for m in masks]).astype(np.int64)
    inter = stack @ stack.T
    area = stack.sum(1)
    union = area[:, None] + area[None, :] - inter
    with np.errstate(invalid="ignore", divide="ignore"):
        iou = np.where(union > 0, inter / union, 0.0)
        subset = np.where(area[:, None] > 0, inter / area[:, None], 0.0)
    na = 12
    return {
        "masks": [rle_rows(m) for m in masks],
        "intersection": inter.ravel().tolist(),
        "iou": iou.ravel().tolist(),
        "subset": subset.ravel().tolist(),
        "between_split": na,
        "iou_between": iou[:na, na:].ravel().tolist(),
    }


def ssf_paper_loop(masks, min_area, max_area, tau):
    """Algorithm 1 of the paper, literally, on numpy arrays."""
    idx = [i for i, m in enumerate(masks) if min_area < int(m.sum()) < max_area]
    kept = []
    for a in range(len(idx)):
        si = masks[idx[a]]
        remove = False
        for b in range(a + 1, len(idx)):
            p = np.logical_and(si, masks[idx[b]]).sum() / si.sum()
            if p > tau:
                remove = True
                break
        if not remove:
            kept.append(idx[a])
    return kept


def ssf_matmul(masks, min_area, max_area, tau):
    """The vectorised (matmul) form, cross-checked against the loop."""
    area = np.array([int(m.sum()) for m in masks])
    idx = np.flatnonzero((area > min_area) & (area < max_area))
    if idx.size == 0:
        return []
    s = np.stack([masks[i].ravel() for i in idx]).astype(np.float32)
    inter = s @ s.T
    p = inter / area[idx][:, None]
    upper = np.triu(p > tau, k=1)
    return [int(idx[a]) for a in range(idx.size) if not upper[a].any()]


def gen_ssf(rng):
    h, w = 240, 320
    masks = sam_like_masks(rng, 60, h, w)
    masks.append(np.zeros((h, w), bool))
    cases = []
    for min_a, max_a, tau in [(400, 50000, 0.75), (400, 50000, 0.5), (100, 20000, 0.9),
                              (0, 10**9, 0.75), (400, 50000, 1.0), (50000, 400, 0.75)]:
        kept = ssf_paper_loop(masks, min_a, max_a, tau)
        assert kept == ssf_matmul(masks, min_a, max_a, tau)
        cases.append({"min_area": min_a, "max_area": max_a, "tau": tau, "kept": kept})
    return {"masks": [rle_rows(m) for m in masks], "cases": cases}


ANGLES = [0, 45, 90, 137.5, -30, 180, 315, 270, 1e-3, 720.25]


def gen_rotate(rng):
    shapes = [(23, 37), (64, 64), (70, 130), (1, 5)]
    cases = []
    for (h, w) in shapes:
        m = smooth_noise(rng, h, w, 5, 0.5) | rect(h, w, 0, 0, 2, 3)
        img = Image.fromarray((m * 255).astype(np.uint8))
        assert img.mode == "L"
        img1 = img.convert("1")
        centres = [None, (w / 2, h / 2), (10.3, 5.7), (0, 0), (w - 0.5, -3.25)]
        outs = []
        for angle in ANGLES:
            for c in centres:
                r = img.rotate(angle, resample=Image.Resampling.NEAREST, expand=False, center=c)
                r1 = img1.rotate(angle, resample=Image.Resampling.NEAREST, expand=False, center=c)
                a = np.asarray(r) > 0
                assert (a == (np.asarray(r1) > 0)).all(), "mode 1 and L disagree"
                outs.append({"angle": angle, "center": None if c is None else [float(c[0]), float(c[1])],
                             "expand": False, "out": rle_rows(a)})
            r = img.rotate(angle, resample=Image.Resampling.NEAREST, expand=True)
            outs.append({"angle": angle, "center": None, "expand": True,
                         "out": rle_rows(np.asarray(r) > 0)})
        # quarter turns (Transpose.ROTATE_90 = counter-clockwise)
        quarter = [rle_rows(np.asarray(img.transpose(t)) > 0) for t in
                   (Image.Transpose.ROTATE_90, Image.Transpose.ROTATE_180, Image.Transpose.ROTATE_270)]
        cases.append({"mask": rle_rows(m), "rotations": outs, "quarter_turns": quarter})
    return {"cases": cases}


def remove_small_regions_upstream(mask, area_thresh, mode):
    """segment-anything utils/amg.py remove_small_regions, same semantics:
    8-connected components of the mask (islands) or of its complement
    (holes); label 0 is always kept as is; components below the threshold
    are filled (holes) or removed (islands); if every island is small, the
    first largest is kept; returns (mask, modified)."""
    holes = mode == "holes"
    work = (holes ^ mask).astype(np.uint8)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(work, connectivity=8)
    sizes = stats[:, -1][1:]
    small = [k + 1 for k, s in enumerate(sizes) if s < area_thresh]
    if not small:
        return mask, False
    fill = [0] + small
    if not holes:
        fill = [k for k in range(n) if k not in fill]
        if not fill:
            fill = [int(np.argmax(sizes)) + 1]
    return np.isin(labels, fill), True


def gen_components(rng):
    cases = []
    specs = [(97, 131, 4, 0.5), (60, 64, 3, 0.55), (33, 200, 2, 0.6), (128, 70, 6, 0.48),
             (1, 40, 1, 0.5), (41, 1, 1, 0.5), (50, 50, 2, 0.7)]
    for (h, w, k, t) in specs:
        m = smooth_noise(rng, h, w, k, t)
        # specks: tiny islands and pinholes
        specks = rng.random((h, w)) < 0.01
        m = m ^ specks
        comp = {}
        for conn in (4, 8):
            n, labels, stats, _ = cv2.connectedComponentsWithStats(m.astype(np.uint8), connectivity=conn)
            comp[str(conn)] = {
                "n_labels": int(n),
                "areas": stats[1:, cv2.CC_STAT_AREA].astype(int).tolist(),
                "bboxes": stats[1:, :4].astype(int).tolist(),  # left, top, width, height
                "background": int(stats[0, cv2.CC_STAT_AREA]),
                "labels": labels.ravel().astype(int).tolist() if h * w <= 4096 else None,
            }
        rsr = []
        for thresh in (1, 3, 10, 40, 200, 1e9):
            for mode in ("holes", "islands"):
                out, changed = remove_small_regions_upstream(m, thresh, mode)
                rsr.append({"thresh": thresh, "mode": mode, "changed": bool(changed),
                            "out": rle_rows(out)})
        cases.append({"mask": rle_rows(m), "components": comp, "remove_small_regions": rsr})
    # a tie among equal largest islands that are all small: order decides
    # raster order and 2x2-block order disagree: (0, 9) comes first in raster
    # order, (1, 1) in block order (block (0, 0) before block (0, 4)).
    m = np.zeros((8, 12), bool)
    m[0, 9:11] = True
    m[1, 1:3] = True
    m[6, 5:7] = True
    out, changed = remove_small_regions_upstream(m, 100, "islands")
    n, labels, stats, _ = cv2.connectedComponentsWithStats(m.astype(np.uint8), connectivity=8)
    cases.append({"mask": rle_rows(m),
                  "components": {"8": {"n_labels": int(n),
                                       "areas": stats[1:, cv2.CC_STAT_AREA].astype(int).tolist(),
                                       "bboxes": stats[1:, :4].astype(int).tolist(),
                                       "background": int(stats[0, cv2.CC_STAT_AREA]),
                                       "labels": labels.ravel().astype(int).tolist()}},
                  "remove_small_regions": [{"thresh": 100, "mode": "islands", "changed": bool(changed),
                                            "out": rle_rows(out)}]})
    return {"cases": cases}


def write(path: pathlib.Path, obj) -> None:
    path.write_text(json.dumps(obj, separators=(",", ":")) + "\n")


def generate(out_dir: pathlib.Path) -> None:
    out = pathlib.Path(out_dir) / "masks"
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(SEED)
    versions = {"numpy": np.__version__, "pillow": Image.__version__, "opencv": cv2.__version__,
                "seed": SEED, "generator": "tools/parity/kernels_masks.py"}
    write(out / "pairwise.json", {"meta": versions, **gen_pairwise(rng)})
    write(out / "ssf.json", {"meta": versions, **gen_ssf(rng)})
    write(out / "rotate.json", {"meta": versions, **gen_rotate(rng)})
    write(out / "components.json", {"meta": versions, **gen_components(rng)})


if __name__ == "__main__":
    root = pathlib.Path(__file__).resolve().parent.parent.parent
    generate(root / "tests" / "fixtures" / "kernels")
    print("kernels_masks: done")
