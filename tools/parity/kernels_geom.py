"""Golden fixtures for the geometry/RLE half of tog-kernels.

Called by tools/parity/kernels.py (``generate(out_dir)``) or directly:

    python tools/parity/kernels_geom.py     # from the repository root

Writes tests/fixtures/kernels/geom/{rle,polygon,boxes,rotated}.json from
pycocotools, torchvision and shapely. Seeded, so reruns give the same files.

Masks are stored as hex of ``numpy.packbits`` over the row-major pixels
(first pixel = most significant bit of the first byte).
"""
import json
import math
import pathlib

import numpy as np
import shapely
import torch
import torchvision
from pycocotools import mask as mask_utils

SEED = 20261214


def hexmask(m):
    return np.packbits(m.astype(np.uint8).reshape(-1)).tobytes().hex()


def sam_like(rng, h, w, kind=None):
    """A blob, rectangle or union of both, like SAM's automatic masks."""
    yy, xx = np.mgrid[0:h, 0:w]
    kind = kind or rng.choice(["ellipse", "rect", "union", "ring"])
    m = np.zeros((h, w), bool)

    def ellipse():
        cy, cx = rng.uniform(-0.1, 1.1) * h, rng.uniform(-0.1, 1.1) * w
        ry, rx = rng.uniform(0.05, 0.5) * h + 0.5, rng.uniform(0.05, 0.5) * w + 0.5
        t = rng.uniform(0, math.pi)
        dx, dy = xx - cx, yy - cy
        u = dx * math.cos(t) + dy * math.sin(t)
        v = -dx * math.sin(t) + dy * math.cos(t)
        return (u / rx) ** 2 + (v / ry) ** 2 <= 1

    def rect():
        y0, x0 = rng.integers(0, h), rng.integers(0, w)
        y1, x1 = rng.integers(y0, h + 1), rng.integers(x0, w + 1)
        r = np.zeros((h, w), bool)
        r[y0 : y1 + 1, x0 : x1 + 1] = True
        return r

    if kind == "ellipse":
        m = ellipse()
    elif kind == "rect":
        m = rect()
    elif kind == "union":
        m = ellipse() | rect()
    else:
        m = ellipse() & ~ellipse()
    return m


def rle_of(m):
    return mask_utils.encode(np.asfortranarray(m.astype(np.uint8)))


def uncompressed_counts(r):
    """Counts of a compressed RLE through pycocotools' own decoder."""
    # frPyObjects of the string form gives the same RLE; decode it to counts
    # by re-encoding column-major runs of the decoded mask.
    m = mask_utils.decode(r)
    flat = m.reshape(-1, order="F")
    counts = []
    p, c = 0, 0
    for v in flat:
        if v != p:
            counts.append(c)
            c = 0
            p = v
        c += 1
    counts.append(c)
    return counts


def rle_fixtures(rng):
    sizes = [(1, 1), (1, 7), (7, 1), (3, 5), (5, 3), (2, 64), (64, 2), (63, 65),
             (64, 64), (65, 129), (100, 130), (31, 200)]
    masks = []
    for h, w in sizes:
        cases = [np.zeros((h, w), bool), np.ones((h, w), bool)]
        for _ in range(3):
            cases.append(sam_like(rng, h, w))
        cases.append(rng.random((h, w)) < 0.5)  # salt and pepper
        for m in cases:
            r = rle_of(m)
            s = r["counts"].decode()
            counts = uncompressed_counts(r)
            # Cross-check: pycocotools decodes our uncompressed counts the same.
            r2 = mask_utils.frPyObjects({"size": [h, w], "counts": counts}, h, w)
            assert r2["counts"] == r["counts"]
            masks.append({
                "h": h, "w": w, "mask": hexmask(m), "counts": counts, "string": s,
                "area": int(mask_utils.area(r)), "bbox": [float(v) for v in mask_utils.toBbox(r)],
            })
    # IoU and merge groups: several same-size masks each.
    groups = []
    for h, w in [(1, 1), (5, 3), (63, 65), (100, 130)]:
        ms = [sam_like(rng, h, w) for _ in range(9)]
        ms.append(np.zeros((h, w), bool))
        ms.append(np.ones((h, w), bool))
        ms.append(ms[0].copy())
        rles = [rle_of(m) for m in ms]
        dt, gt = rles[:7], rles[5:]
        crowd = [bool(rng.random() < 0.4) for _ in gt]
        iou = mask_utils.iou(dt, gt, crowd)
        iou0 = mask_utils.iou(dt, gt, [0] * len(gt))
        merges = []
        for sel in [[0, 1], [1, 2, 3], [0, 9], [4, 10], [0, 11], list(range(12))]:
            u = mask_utils.merge([rles[i] for i in sel], intersect=False)
            i = mask_utils.merge([rles[i] for i in sel], intersect=True)
            merges.append({"members": sel, "union": u["counts"].decode(),
                           "intersection": i["counts"].decode()})
        groups.append({
            "h": h, "w": w, "strings": [r["counts"].decode() for r in rles],
            "dt": list(range(0, 7)), "gt": list(range(5, len(rles))), "iscrowd": crowd,
            "iou": np.asarray(iou).tolist(), "iou_no_crowd": np.asarray(iou0).tolist(),
            "merges": merges,
        })
    # Large SAM-like masks: the string form only (decode → encode round trip,
    # area and box).
    large = []
    for kind in ["ellipse", "rect", "union", "ring"]:
        m = sam_like(rng, 480, 640, kind)
        r = rle_of(m)
        large.append({"h": 480, "w": 640, "string": r["counts"].decode(),
                      "area": int(mask_utils.area(r)),
                      "bbox": [float(v) for v in mask_utils.toBbox(r)]})
    return {"masks": masks, "groups": groups, "large": large}


def polygon_fixtures(rng):
    cases = []

    def add(h, w, polys, note):
        rles = mask_utils.frPyObjects(polys, h, w)
        merged = mask_utils.merge(rles)
        cases.append({
            "h": h, "w": w, "note": note, "polygons": polys,
            "each": [r["counts"].decode() for r in rles],
            "merged": merged["counts"].decode(),
            "area": int(mask_utils.area(merged)),
        })

    for i in range(40):
        h, w = int(rng.integers(1, 120)), int(rng.integers(1, 120))
        polys = []
        for _ in range(int(rng.integers(1, 4))):
            k = int(rng.integers(3, 12))
            cx, cy = rng.uniform(-0.2, 1.2) * w, rng.uniform(-0.2, 1.2) * h
            ang = np.sort(rng.uniform(0, 2 * math.pi, k))
            rad = rng.uniform(0.5, 0.6 * max(h, w), k)
            xy = np.stack([cx + rad * np.cos(ang), cy + rad * np.sin(ang)], 1)
            if i % 3 == 0:
                xy = np.round(xy * 2) / 2  # half-pixel vertices
            if i % 7 == 0:
                xy = np.concatenate([xy, xy[-1:]], 0)  # repeated vertex
            polys.append([float(v) for v in xy.reshape(-1)])
        add(h, w, polys, "random star")
    add(10, 10, [[1.0, 1.0, 8.0, 1.0, 8.0, 8.0, 1.0, 8.0]], "square")
    add(10, 10, [[1.0, 1.0, 1.0, 8.0, 8.0, 8.0, 8.0, 1.0]], "square, other winding")
    add(10, 10, [[0.0, 0.0, 10.0, 0.0, 10.0, 10.0, 0.0, 10.0]], "whole image")
    add(10, 10, [[2.0, 2.0, 5.0, 5.0, 8.0, 8.0]], "collinear")
    add(10, 10, [[3.3, 3.3, 3.3, 3.3, 3.3, 3.3]], "one point thrice")
    add(10, 12, [[-5.0, -5.0, 20.0, -3.0, 4.0, 30.0]], "beyond the image")
    add(7, 9, [[0.5, 0.5, 6.5, 0.5, 3.5, 5.5], [4.0, 1.0, 8.9, 1.0, 8.9, 6.9, 4.0, 6.9]],
        "two overlapping parts")
    add(1, 1, [[0.0, 0.0, 1.0, 0.0, 1.0, 1.0]], "1x1 image")
    boxes = []
    for _ in range(10):
        h, w = int(rng.integers(1, 60)), int(rng.integers(1, 60))
        bb = [float(rng.uniform(-5, w)), float(rng.uniform(-5, h)),
              float(rng.uniform(0, w)), float(rng.uniform(0, h))]
        r = mask_utils.frPyObjects(np.array([bb], dtype=np.float64), h, w)[0]
        boxes.append({"h": h, "w": w, "bbox": bb, "string": r["counts"].decode()})
    return {"polygons": cases, "bboxes": boxes}


def random_boxes(g, n, dtype):
    xy = torch.rand(n, 2, generator=g, dtype=torch.float64) * 100
    wh = torch.rand(n, 2, generator=g, dtype=torch.float64) * 30
    b = torch.cat([xy, xy + wh], 1)
    b = torch.round(b * 16) / 16  # short exact decimals (and more exact ties)
    b[::17, 2] = b[::17, 0]  # some zero-width boxes
    if n > 5:
        b[5] = b[3]  # duplicates
    return b.to(dtype)


def box_fixtures():
    g = torch.Generator().manual_seed(SEED)
    out = {}
    for name, dt in [("f32", torch.float32), ("f64", torch.float64)]:
        a, b = random_boxes(g, 25, dt), random_boxes(g, 18, dt)
        iou = torchvision.ops.box_iou(a, b)
        iou = torch.nan_to_num(iou, nan=0.0)
        nms_cases = []
        for n, levels, thr in [(200, 5, 0.5), (300, 1000, 0.3), (150, 2, 0.7), (1000, 20, 0.5),
                               (50, 1, 0.0), (0, 1, 0.5), (1500, 10, 0.5)]:
            bx = random_boxes(g, max(n, 1), dt)[:n]
            sc = (torch.randint(0, levels, (n,), generator=g).to(dt) / levels)
            cls = torch.randint(0, 4, (n,), generator=g)
            keep = torchvision.ops.nms(bx, sc, thr)
            bkeep = torchvision.ops.batched_nms(bx, sc, cls, thr)
            # Above 4000 coordinates torchvision's batched_nms runs per class and
            # orders the result with an unstable sort: only the set and the
            # descending scores are defined then.
            nms_cases.append({"boxes": bx.tolist(), "scores": sc.tolist(), "classes": cls.tolist(),
                              "thr": thr, "keep": keep.tolist(), "batched_keep": bkeep.tolist(),
                              "batched_order_exact": bx.numel() <= 4000})
        out[name] = {"a": a.tolist(), "b": b.tolist(), "iou": iou.tolist(), "nms": nms_cases}
    return out


def rect_poly(r):
    cx, cy, w, h, t = r
    c, s = math.cos(t), math.sin(t)
    u, v = (c * w / 2, s * w / 2), (-s * h / 2, c * h / 2)
    return shapely.Polygon([
        (cx - u[0] - v[0], cy - u[1] - v[1]), (cx + u[0] - v[0], cy + u[1] - v[1]),
        (cx + u[0] + v[0], cy + u[1] + v[1]), (cx - u[0] + v[0], cy - u[1] + v[1])])


def shapely_iou(a, b):
    pa, pb = rect_poly(a), rect_poly(b)
    i = pa.intersection(pb).area
    u = pa.area + pb.area - i
    return i, (i / u if u > 0 and i > 0 else 0.0)


def rotated_fixtures(rng):
    pairs = []

    def add(a, b, note):
        i, iou = shapely_iou(a, b)
        pairs.append({"a": list(map(float, a)), "b": list(map(float, b)),
                      "inter": i, "iou": iou, "note": note})

    for _ in range(300):
        a = [rng.uniform(0, 100), rng.uniform(0, 100), rng.uniform(1, 40), rng.uniform(1, 40),
             rng.uniform(-math.pi, math.pi)]
        b = [a[0] + rng.normal(0, 15), a[1] + rng.normal(0, 15), rng.uniform(1, 40),
             rng.uniform(1, 40), rng.uniform(-math.pi, math.pi)]
        add(a, b, "random")
    for t in [0.0, 0.3, math.pi / 2, 2.0, -1.0]:
        add([50, 50, 20, 10, t], [50, 50, 20, 10, t], "identical")
        add([50, 50, 20, 10, t], [50, 50, 10, 20, t + math.pi / 2], "identical, swapped sides")
        add([50, 50, 20, 10, t], [50, 50, 20, 10, t + math.pi], "identical, half turn")
        add([50, 50, 20, 10, t], [50, 50, 8, 4, t + 0.2], "contained")
        add([50, 50, 20, 10, t], [150, 50, 20, 10, t], "disjoint")
    add([10, 10, 10, 10, 0], [20, 10, 10, 10, 0], "touching edge")
    add([10, 10, 10, 10, 0], [20, 20, 10, 10, 0], "touching corner")
    add([10, 10, 10, 10, 0], [20, 10, 10, 4, 0], "touching, partial edge")
    add([10, 10, 10, 10, 0], [10 + 5 + 5 * math.sqrt(2) / 2, 10, 10 / math.sqrt(2) * 1.0,
                                10 / math.sqrt(2), math.pi / 4], "diamond touching")
    add([10, 10, 10, 10, 0], [15, 10, 10, 10, math.pi / 4], "diamond on edge")
    add([0, 0, 4, 2, 0], [0, 0, 2, 4, 0], "cross")
    add([1e3, 1e3, 30, 2, 0.7], [1e3 + 0.5, 1e3, 30, 2, 0.7001], "thin, nearly parallel")
    # Rotated NMS reference: greedy by stable descending score with shapely IoU.
    nms_cases = []
    for n, thr in [(60, 0.1), (80, 0.3), (40, 0.5)]:
        rects = [[float(rng.uniform(0, 60)), float(rng.uniform(0, 60)), float(rng.uniform(2, 30)),
                  float(rng.uniform(2, 30)), float(rng.uniform(-math.pi, math.pi))] for _ in range(n)]
        scores = [float(s) for s in np.round(rng.random(n) * 10) / 10]
        order = sorted(range(n), key=lambda i: -scores[i])  # Python's sort is stable
        sup, keep = [False] * n, []
        for oi, i in enumerate(order):
            if sup[i]:
                continue
            keep.append(i)
            for j in order[oi + 1:]:
                if not sup[j] and shapely_iou(rects[i], rects[j])[1] > thr:
                    sup[j] = True
        nms_cases.append({"rects": rects, "scores": scores, "thr": thr, "keep": keep})
    # Rasterisation: pixel centres covered by the shapely polygon.
    raster = []
    for _ in range(12):
        h, w = int(rng.integers(1, 50)), int(rng.integers(1, 50))
        r = [float(rng.uniform(-5, w + 5)), float(rng.uniform(-5, h + 5)), float(rng.uniform(0.5, 40)),
             float(rng.uniform(0.5, 40)), float(rng.uniform(-math.pi, math.pi))]
        yy, xx = np.mgrid[0:h, 0:w]
        m = shapely.intersects_xy(rect_poly(r), xx.ravel() + 0.5, yy.ravel() + 0.5).reshape(h, w)
        raster.append({"h": h, "w": w, "rect": r, "mask": hexmask(m)})
    return {"pairs": pairs, "nms": nms_cases, "raster": raster}


def generate(out_dir: pathlib.Path):
    d = pathlib.Path(out_dir) / "geom"
    d.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(SEED)
    parts = {
        "rle": rle_fixtures(rng),
        "polygon": polygon_fixtures(rng),
        "boxes": box_fixtures(),
        "rotated": rotated_fixtures(rng),
    }
    versions = {"pycocotools": "2.0.11", "torch": torch.__version__,
                "torchvision": torchvision.__version__, "shapely": shapely.__version__,
                "numpy": np.__version__}
    for name, body in parts.items():
        body = {"generator": "tools/parity/kernels_geom.py", "versions": versions, **body}
        with open(d / f"{name}.json", "w") as f:
            json.dump(body, f, separators=(",", ":"))


if __name__ == "__main__":
    root = pathlib.Path(__file__).resolve().parent.parent.parent
    generate(root / "tests" / "fixtures" / "kernels")
