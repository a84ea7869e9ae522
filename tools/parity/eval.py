"""Writes the golden fixtures of tog-eval under tests/fixtures/eval/.

    .venv/bin/python tools/parity/eval.py        # from the repository root

Two seeded mini-datasets in TD-TOG annotation format (a *category* split with
single- and multi-object scenes of KC-KSC / KC-USC / UC-USC objects, and a
*subcategory* split), each with a predictions file (perfect, noisy, wrong,
empty and missing trials; polygons, compressed and uncompressed RLE; crowd
and non-crowd ground truth) and the expected scores:

- segmentation: pycocotools COCOeval (iouType 'segm'), all 12 stats, class-
  agnostic (useCats=0) and per category (useCats=1), per scene group;
  mean best IoU per ground-truth instance;
- per-trial recognition, affordance pixel F1, grasp and task-oriented grasp
  correctness, by an independent Python reference of docs/reference.md ("Evaluation")
  (rotated IoU with shapely polygons), and their group aggregates.

Files: <name>.annotations.json, <name>.predictions.jsonl, <name>.expected.json.

    .venv/bin/python tools/parity/eval.py --bench DIR

instead writes a TD-TOG-sized benchmark (225 scenes of 640x480, 1-5 objects,
20-60 segments per scene) to DIR (not a fixture) and times pycocotools on it.
"""
import copy
import json
import math
import pathlib

import numpy as np
from pycocotools import mask as mask_utils
from pycocotools.coco import COCO
from pycocotools.cocoeval import COCOeval
from shapely.geometry import Polygon

ROOT = pathlib.Path(__file__).resolve().parent.parent.parent
OUT = ROOT / "tests" / "fixtures" / "eval"
W, H = 192, 144
FP_RANGE = (0, 4)  # false-positive segments per scene

# The paper's task table: (task, rule, categories or None = all / all-but-cable).
TASKS = [
    ("transport", "", None), ("handover", "NOT grasp", "allbutcable"),
    ("brushing", "grasp", ["hairbrush", "toothbrush"]), ("clamping", "grasp", ["clip", "tongs"]),
    ("connecting", "connect", ["cable"]), ("cutting", "grasp", ["pizza cutter", "scissors"]),
    ("flipping", "grasp", ["spatula"]), ("frying", "grasp", ["pan"]), ("gluing", "grasp", ["glue"]),
    ("grating", "grasp", ["grater"]), ("hitting", "grasp", ["hammer", "tenderizer"]),
    ("measuring", "grasp", ["thermometer"]), ("opening", "open", ["toothpaste", "vitamin"]),
    ("painting", "NOT paint", ["paint brush", "paint roller"]), ("peeling", "grasp", ["peeler"]),
    ("scooping", "grasp", ["measuring cup", "spoon"]), ("screwing", "NOT screw", ["screw", "screwdriver"]),
    ("scrubbing", "grasp", ["dish brush"]), ("shaving", "grasp", ["razor"]),
    ("sweeping", "NOT contain", ["dustpan"]), ("writing", "grasp", ["marker", "pen"]),
]
KNOWN = {"glue", "pen", "screwdriver", "razor", "spatula", "clip", "dishbrush", "controller", "grater",
         "toothpaste", "hammer", "scissors", "paintbrush", "pan", "spoon"}
AFFORDANCES = ["grasp", "connect", "paint", "contain", "screw", "open", "hit"]


def norm(name):
    return "".join(c.lower() for c in name if c.isalnum())


def applicable(category, affs):
    out = []
    for task, rule, cats in TASKS:
        if cats is None:
            ok = True
        elif cats == "allbutcable":
            ok = norm(category) != "cable"
        else:
            ok = norm(category) in {norm(c) for c in cats}
        if not ok:
            continue
        if rule and not rule.startswith("NOT") and rule not in affs:
            continue
        out.append((task, rule))
    return out


def subsplit(category, name):
    if norm(category) not in KNOWN:
        return "UC-USC"
    return "KC-KSC" if name.rsplit("_", 1)[1] in ("01", "02", "03") else "KC-USC"


# ---------------------------------------------------------------- shapes

def random_polygon(rng, cx, cy, r):
    n = int(rng.integers(5, 10))
    ang = np.sort(rng.uniform(0, 2 * np.pi, n))
    rad = rng.uniform(0.6, 1.0, n) * r
    pts = np.stack([cx + rad * np.cos(ang), cy + rad * np.sin(ang)], axis=1)
    pts = np.round(pts, 2)
    return [float(v) for v in pts.ravel()]


def poly_mask(polys):
    rles = mask_utils.frPyObjects(polys, H, W)
    return mask_utils.decode(mask_utils.merge(rles)).astype(bool)


def encode(m):
    r = mask_utils.encode(np.asfortranarray(m.astype(np.uint8)))
    r["counts"] = r["counts"].decode("ascii")
    return r


def uncompressed(m):
    flat = m.astype(np.uint8).ravel(order="F")
    counts, cur, run = [], 0, 0
    for v in flat:
        if v != cur:
            counts.append(run)
            run, cur = 0, v
        run += 1
    counts.append(run)
    return {"size": [H, W], "counts": [int(c) for c in counts]}


def decode(seg):
    if isinstance(seg, list):
        return poly_mask(seg)
    if isinstance(seg["counts"], list):
        return mask_utils.decode(mask_utils.frPyObjects(seg, H, W)).astype(bool)
    return mask_utils.decode({"size": seg["size"], "counts": seg["counts"].encode("ascii")}).astype(bool)


def shift(m, dx, dy):
    out = np.zeros_like(m)
    ys, xs = np.nonzero(m)
    ys2, xs2 = ys + dy, xs + dx
    ok = (ys2 >= 0) & (ys2 < H) & (xs2 >= 0) & (xs2 < W)
    out[ys2[ok], xs2[ok]] = True
    return out


def blob(rng):
    cx, cy = rng.uniform(10, W - 10), rng.uniform(10, H - 10)
    return poly_mask([random_polygon(rng, cx, cy, rng.uniform(4, 25))])


# ---------------------------------------------------------------- dataset

def make_dataset(rng, scenes, kind):
    """`scenes`: list of lists of (subcategory name, radius). Returns the COCO dict."""
    names = sorted({n for s in scenes for n, _ in s})
    categories = []
    for i, n in enumerate(names):
        c = {"id": i + 1, "name": n, "supercategory": n.rsplit("_", 1)[0]}
        if i == 2:
            del c["supercategory"]  # derived from the name by the loader
        categories.append(c)
    cat_id = {n: i + 1 for i, n in enumerate(names)}
    supers = sorted({n.rsplit("_", 1)[0] for n in names})
    ds = {
        "info": {"description": f"tog-eval parity mini-dataset ({kind} split)"},
        "images": [], "annotations": [], "categories": categories,
        "super_categories": [{"id": i + 1, "name": s} for i, s in enumerate(supers)],
        "affordances": [{"id": i + 1, "name": a} for i, a in enumerate(AFFORDANCES)],
    }
    ann_id, grasp_id = 1, 1
    for img_i, scene in enumerate(scenes):
        image_id = img_i + 1
        ds["images"].append({"id": image_id, "width": W, "height": H,
                             "file_name": f"rgb/{image_id:04d}.png", "depth_name": f"depth/{image_id:04d}.png"})
        for obj_i, (name, r) in enumerate(scene):
            cx = rng.uniform(r * 0.7, W - r * 0.7)
            cy = rng.uniform(r * 0.7, H - r * 0.7)
            polys = [random_polygon(rng, cx, cy, r)]
            if ann_id % 5 == 0:  # a two-part object
                polys.append(random_polygon(rng, min(W - 5, cx + r), cy, r * 0.3))
            m = poly_mask(polys)
            fmt = ann_id % 3
            seg = polys if fmt == 0 else (encode(m) if fmt == 1 else uncompressed(m))
            category = name.rsplit("_", 1)[0]
            affs = []
            # grasp: a half-plane box (as a polygon) over part of the object; other: the rest, as RLE.
            x0, y0, bw, bh = mask_utils.toBbox(encode(m))
            cut = x0 + bw * rng.uniform(0.3, 0.7)
            grasp_poly = [[float(x0 - 1), float(y0 - 1), float(cut), float(y0 - 1), float(cut), float(y0 + bh + 1),
                           float(x0 - 1), float(y0 + bh + 1)]]
            if category != "cable":
                affs.append({"aff_id": 1, "segmentation": grasp_poly})
            other = {"cable": "connect", "paint_brush": "paint", "dustpan": "contain", "screwdriver": "screw",
                     "toothpaste": "open", "hammer": "hit"}.get(category)
            if other is not None:
                rest = m & ~poly_mask(grasp_poly)
                affs.append({"aff_id": AFFORDANCES.index(other) + 1, "segmentation": encode(rest)})
            grasps = []
            ys, xs = np.nonzero(m)
            for _ in range(int(rng.integers(2, 5))):
                k = int(rng.integers(len(xs)))
                t = float(rng.uniform(-np.pi / 2, np.pi / 2))
                grasps.append([round(float(xs[k]) + 0.5, 3), round(float(ys[k]) + 0.5, 3),
                               round(float(rng.uniform(8, 30)), 3), round(float(rng.uniform(4, 12)), 3), round(t, 5)])
            if ann_id == 4:
                grasps[0][4] = round(np.pi / 2 - 0.05, 5)  # angle near +pi/2 (wraps against -pi/2)
            ann = {"id": ann_id, "image_id": image_id, "category_id": cat_id[name], "segmentation": seg,
                   "area": float(m.sum()), "bbox": [float(v) for v in mask_utils.toBbox(encode(m))], "iscrowd": 0,
                   "affordances": affs, "grasps": grasps, "grasps_id": list(range(grasp_id, grasp_id + len(grasps)))}
            if ann_id == 7:
                del ann["area"]  # the loader defaults to the mask area
            grasp_id += len(grasps)
            ann_id += 1
            ds["annotations"].append(ann)
    return ds


def add_crowd(rng, ds, image_id):
    m = blob(rng) | blob(rng)
    ds["annotations"].append({"id": 900 + image_id, "image_id": image_id, "category_id": 1, "segmentation": encode(m),
                              "area": float(m.sum()), "bbox": [float(v) for v in mask_utils.toBbox(encode(m))],
                              "iscrowd": 1})


# ---------------------------------------------------------------- references

def gt_region(ann, rule, aff_names):
    m = decode(ann["segmentation"])
    affs = {}
    for a in ann.get("affordances", []):
        n = aff_names[a["aff_id"]]
        affs[n] = affs.get(n, np.zeros_like(m)) | decode(a["segmentation"])
    if not rule:
        return m
    if rule.startswith("NOT "):
        a = rule[4:]
        return m & ~affs[a] if a in affs else m
    return m & affs[rule] if rule in affs else np.zeros_like(m)


def corners(g):
    cx, cy, w, h, t = g[:5]
    c, s = math.cos(t), math.sin(t)
    return [(cx + a * c - b * s, cy + a * s + b * c) for a, b in
            [(-w / 2, -h / 2), (w / 2, -h / 2), (w / 2, h / 2), (-w / 2, h / 2)]]


def rot_iou(a, b):
    pa, pb = Polygon(corners(a)), Polygon(corners(b))
    inter = pa.intersection(pb).area
    union = pa.area + pb.area - inter
    return inter / union if union > 0 else 0.0


def angle_diff(a, b):
    d = abs(a - b) % math.pi
    return min(d, math.pi - d)


def grasp_ok(g, gts):
    return any(angle_diff(g[4], t[4]) < math.pi / 6 and rot_iou(g, t) > 0.25 for t in gts)


def macro_f1(pairs):
    labels = sorted({t for t, _ in pairs})
    if not labels:
        return 0.0
    f1s = []
    for lab in labels:
        tp = sum(1 for t, p in pairs if t == lab and p == lab)
        fp = sum(1 for t, p in pairs if t != lab and p == lab)
        fn = sum(1 for t, p in pairs if t == lab and p != lab)
        pr = tp / (tp + fp) if tp + fp else 0.0
        rc = tp / (tp + fn) if tp + fn else 0.0
        f1s.append(2 * pr * rc / (pr + rc) if pr + rc else 0.0)
    return sum(f1s) / len(f1s)


def coco_stats(ds, results, img_ids, use_cats):
    gt = COCO()
    gt.dataset = copy.deepcopy(ds)
    for a in gt.dataset["annotations"]:
        if "area" not in a:
            a["area"] = float(decode(a["segmentation"]).sum())
    gt.createIndex()
    res = copy.deepcopy(results)
    if not use_cats:
        cmin = min(c["id"] for c in ds["categories"])
        for r in res:
            r["category_id"] = cmin
    dt = gt.loadRes(res)
    ev = COCOeval(gt, dt, "segm")
    ev.params.imgIds = sorted(img_ids)
    ev.params.useCats = int(use_cats)
    ev.evaluate()
    ev.accumulate()
    ev.summarize()
    return [float(x) for x in ev.stats]


# ---------------------------------------------------------------- predictions

def make_predictions(rng, ds, kind):
    aff_names = {a["id"]: a["name"] for a in ds["affordances"]}
    cats = {c["id"]: c for c in ds["categories"]}
    def sup(c):
        return c.get("supercategory") or c["name"].rsplit("_", 1)[0]
    trials = []
    for im in ds["images"]:
        objs = [a for a in ds["annotations"] if a["image_id"] == im["id"] and not a["iscrowd"]]
        for a in objs:
            c = cats[a["category_id"]]
            names = [aff_names[x["aff_id"]] for x in a.get("affordances", [])]
            for task, rule in applicable(sup(c), names):
                trials.append({"image": im, "ann": a, "objs": objs, "task": task, "rule": rule,
                               "object": c["name"], "category": sup(c), "multi": len(objs) > 1})
    lines, results, segs_done = [], [], set()
    for i, t in enumerate(trials):
        mode = ["perfect", "noisy", "noisy", "wrong", "empty", "missing", "noisy"][i % 7]
        a, im = t["ann"], t["image"]
        if mode == "missing":
            continue
        m = decode(a["segmentation"])
        q = gt_region(a, t["rule"], aff_names)
        g = list(a["grasps"][0])
        rec = {"image_id": im["id"], "object": t["object"], "task": t["task"]}
        if i % 4 != 1:
            rec["annotation_id"] = a["id"]
        if mode == "perfect":
            rec["chosen_segment"], rec["task_region"], grasp = encode(m), encode(q), g + [0.9]
        elif mode == "noisy":
            dx, dy = int(rng.integers(-4, 5)), int(rng.integers(-4, 5))
            rec["chosen_segment"] = encode(shift(m, dx, dy))
            rec["task_region"] = uncompressed(shift(q, -dy, dx)) if i % 2 else encode(shift(q, -dy, dx))
            grasp = [g[0] + rng.uniform(-6, 6), g[1] + rng.uniform(-6, 6), g[2] * rng.uniform(0.6, 1.5),
                     g[3] * rng.uniform(0.6, 1.5), g[4] + rng.uniform(-0.8, 0.8), float(rng.uniform())]
        elif mode == "wrong":
            others = [o for o in t["objs"] if o["id"] != a["id"]]
            wm = decode(others[0]["segmentation"]) if others else shift(m, 30, 0)
            rec["chosen_segment"], rec["task_region"] = encode(wm), encode(wm)
            og = others[0]["grasps"][0] if others else [g[0] + 40, g[1], g[2], g[3], g[4]]
            grasp = list(og) + [0.5]
        else:
            rec["chosen_segment"], rec["task_region"], grasp = None, None, None
        if grasp is not None:
            grasp = [float(v) for v in grasp]
            rec["grasp"] = grasp if i % 3 == 0 else dict(zip(["cx", "cy", "w", "h", "theta_rad", "score"], grasp))
        else:
            rec["grasp"] = None
        if im["id"] not in segs_done and im["id"] % 4 != 3:
            segs_done.add(im["id"])
            segs = []
            for o in t["objs"]:
                om = decode(o["segmentation"])
                r = rng.uniform()
                if r < 0.15:
                    continue  # missed object
                sm = om if r < 0.4 else shift(om, int(rng.integers(-5, 6)), int(rng.integers(-5, 6)))
                segs.append({"segmentation": encode(sm), "score": round(float(rng.uniform(0.3, 1.0)), 4),
                             "category_id": o["category_id"]})
            for _ in range(int(rng.integers(*FP_RANGE))):
                segs.append({"segmentation": encode(blob(rng)), "score": round(float(rng.uniform(0, 0.8)), 4),
                             "category_id": int(rng.choice(list(cats)))})
            for c in ds["annotations"]:
                if c["image_id"] == im["id"] and c["iscrowd"]:
                    cm = decode(c["segmentation"])
                    cm[:, : W // 2] = False  # part of a crowd region: matched to it, hence ignored
                    segs.append({"segmentation": encode(cm), "score": 0.77, "category_id": c["category_id"]})
                    segs.append({"segmentation": encode(decode(c["segmentation"])), "score": 0.66,
                                 "category_id": c["category_id"]})
            if segs:
                segs[-1]["score"] = segs[0]["score"]  # a score tie
            rec["segments"] = segs
            for s in segs:
                results.append({"image_id": im["id"], "category_id": s["category_id"],
                                "segmentation": {"size": s["segmentation"]["size"],
                                                 "counts": s["segmentation"]["counts"]}, "score": s["score"]})
        lines.append(rec)
    return trials, lines, results


def reference(ds, trials, lines, results, kind):
    aff_names = {a["id"]: a["name"] for a in ds["affordances"]}
    cats = {c["id"]: c for c in ds["categories"]}
    anns = {a["id"]: a for a in ds["annotations"]}
    def sup(c):
        return c.get("supercategory") or c["name"].rsplit("_", 1)[0]
    def label(a):
        c = cats[a["category_id"]]
        return sup(c) if kind == "category" else c["name"]
    by_key = {}
    for r in lines:
        aid = r.get("annotation_id")
        if aid is None:
            aid = [a["id"] for a in ds["annotations"] if a["image_id"] == r["image_id"] and not a["iscrowd"]
                   and cats[a["category_id"]]["name"] == r["object"]][0]
        by_key[(r["image_id"], aid, r["task"])] = r
    outcomes = []
    for t in trials:
        a, im = t["ann"], t["image"]
        r = by_key.get((im["id"], a["id"], t["task"]), {})
        recog = None
        if r.get("chosen_segment") is not None:
            cm = decode(r["chosen_segment"])
            best, arg = 0.0, None
            for o in t["objs"]:
                om = decode(o["segmentation"])
                u = (cm | om).sum()
                v = (cm & om).sum() / u if u else 0.0
                if v > best:
                    best, arg = v, o
            if best >= 0.5:
                recog = arg
        q = gt_region(a, t["rule"], aff_names)
        qh = decode(r["task_region"]) if r.get("task_region") is not None else np.zeros_like(q)
        den = q.sum() + qh.sum()
        f1 = 1.0 if den == 0 else 2.0 * (q & qh).sum() / den
        g = r.get("grasp")
        if isinstance(g, dict):
            g = [g["cx"], g["cy"], g["w"], g["h"], g["theta_rad"]]
        gok = g is not None and grasp_ok(g, a["grasps"])
        tok = False
        if gok:
            x, y = math.floor(g[0]), math.floor(g[1])
            tok = 0 <= x < W and 0 <= y < H and bool(q[y, x])
        group = subsplit(t["category"], t["object"]) if kind == "category" else \
            ("KC" if norm(t["category"]) in KNOWN else "UC")
        outcomes.append({"image_id": im["id"], "annotation_id": a["id"], "task": t["task"], "group": group,
                         "multi": t["multi"], "category": t["category"],
                         "predicted": bool(r), "recognised_annotation": recog["id"] if recog else None,
                         "recognition_correct": bool(recog is not None and recog["id"] == a["id"]),
                         "true_label": label(a), "predicted_label": label(recog) if recog else None,
                         "affordance_f1": float(f1), "grasp_correct": bool(gok), "tog_correct": bool(tok)})
    groups = {}
    for o in outcomes:
        s = "multi-object" if o["multi"] else "single-object"
        for k in ["all", f"all/{s}", o["group"], f"{o['group']}/{s}"]:
            groups.setdefault(k, []).append(o)
    trial_metrics = {}
    for k, v in groups.items():
        n = len(v)
        trial_metrics[k] = {
            "trials": n,
            "recognition_accuracy": sum(o["recognition_correct"] for o in v) / n,
            "recognition_f1": macro_f1([(o["true_label"], o["predicted_label"]) for o in v]),
            "affordance_f1": sum(o["affordance_f1"] for o in v) / n,
            "grasp_accuracy": sum(o["grasp_correct"] for o in v) / n,
            "tog_accuracy": sum(o["tog_correct"] for o in v) / n,
        }
    # Scene groups for segmentation.
    scene_groups = {}
    for im in ds["images"]:
        labels = [o["group"] for o in outcomes if o["image_id"] == im["id"]]
        objs = [a for a in ds["annotations"] if a["image_id"] == im["id"] and not a["iscrowd"]]
        s = "multi-object" if len(objs) > 1 else "single-object"
        keys = ["all", f"all/{s}"]
        if labels and all(x == labels[0] for x in labels):
            keys += [labels[0], f"{labels[0]}/{s}"]
        for k in keys:
            scene_groups.setdefault(k, []).append(im["id"])
    first_segs = {}
    for r in lines:
        if "segments" in r and r["image_id"] not in first_segs:
            first_segs[r["image_id"]] = r["segments"]
    segmentation = {}
    for k, ids in scene_groups.items():
        ious = []
        for a in ds["annotations"]:
            if a["image_id"] in ids and not a["iscrowd"]:
                gm = decode(a["segmentation"])
                best = 0.0
                for s in first_segs.get(a["image_id"], []):
                    sm = decode(s["segmentation"])
                    best = max(best, (sm & gm).sum() / (sm | gm).sum())
                ious.append(best)
        segmentation[k] = {
            "images": len(ids), "instances": len(ious),
            "mean_best_iou": float(np.mean(ious)) if ious else 0.0,
            "coco_class_agnostic": coco_stats(ds, results, ids, False),
            "coco_per_category": coco_stats(ds, results, ids, True),
        }
    object_task = {}
    for o in outcomes:
        object_task.setdefault(f"{o['group']}/{o['category']}/{o['task']}", []).append(o)
    object_task = {k: {"trials": len(v), "grasp_accuracy": sum(o["grasp_correct"] for o in v) / len(v),
                       "tog_accuracy": sum(o["tog_correct"] for o in v) / len(v)} for k, v in object_task.items()}
    by_cat = {}
    for o in outcomes:
        by_cat.setdefault(f"{o['group']}/{o['category']}", []).append(o)
    by_cat = {k: {"trials": len(v), "accuracy": sum(o["recognition_correct"] for o in v) / len(v),
                  "f1": macro_f1([(o["true_label"], o["predicted_label"]) for o in v])} for k, v in by_cat.items()}
    return {"split_kind": kind, "trials": outcomes, "trial_metrics": trial_metrics, "segmentation": segmentation,
            "object_task": object_task, "recognition_by_category": by_cat}


def write(name, ds, lines, expected):
    (OUT / f"{name}.annotations.json").write_text(json.dumps(ds, separators=(",", ":")) + "\n")
    with open(OUT / f"{name}.predictions.jsonl", "w") as f:
        for r in lines:
            f.write(json.dumps(r, separators=(",", ":")) + "\n")
    (OUT / f"{name}.expected.json").write_text(json.dumps(expected, indent=1) + "\n")


def main():
    OUT.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(20261214)
    # Category split: distinct categories per scene; KC-KSC (_01), KC-USC (_04), UC-USC (_01).
    scenes = [
        [("hammer_01", 30)],
        [("scissors_04", 22)],
        [("tongs_01", 12)],
        [("cable_01", 14), ("hammer_01", 20), ("pen_01", 8)],
        [("paint_brush_04", 25), ("dustpan_01", 40)],
        [("screwdriver_01", 80)],
        [("toothpaste_04", 16), ("spoon_04", 10), ("glue_01", 20), ("marker_01", 12), ("hammer_04", 28)],
        [("dustpan_01", 18), ("scissors_04", 15)],
        [("pen_01", 6)],
        [("glue_01", 35), ("tongs_01", 25)],
        [("spoon_04", 75)],
        [("cable_01", 20), ("marker_01", 18), ("screwdriver_01", 12)],
    ]
    ds = make_dataset(rng, scenes, "category")
    add_crowd(rng, ds, 4)
    add_crowd(rng, ds, 9)
    ds["images"].append({"id": 13, "width": W, "height": H, "file_name": "rgb/0013.png"})  # an empty scene
    trials, lines, results = make_predictions(rng, ds, "category")
    expected = reference(ds, trials, lines, results, "category")
    write("category", ds, lines, expected)
    print(f"category: {len(trials)} trials, {len(lines)} records")

    # Subcategory split: 2-4 subcategories of one category per scene.
    scenes = [
        [("hammer_01", 20), ("hammer_02", 22), ("hammer_04", 18)],
        [("tongs_01", 15), ("tongs_03", 17)],
        [("pen_01", 8), ("pen_02", 9), ("pen_03", 7), ("pen_04", 10)],
        [("tongs_02", 16), ("tongs_04", 14), ("tongs_01", 15)],
        [("hammer_03", 25), ("hammer_01", 20)],
    ]
    ds = make_dataset(rng, scenes, "subcategory")
    trials, lines, results = make_predictions(rng, ds, "subcategory")
    expected = reference(ds, trials, lines, results, "subcategory")
    write("subcategory", ds, lines, expected)
    print(f"subcategory: {len(trials)} trials, {len(lines)} records")


def bench(out_dir):
    global W, H, FP_RANGE
    import sys
    import time
    W, H, FP_RANGE = 640, 480, (20, 60)
    rng = np.random.default_rng(7)
    names = ["hammer_01", "scissors_04", "tongs_01", "cable_01", "pen_01", "paint_brush_04", "dustpan_01",
             "screwdriver_01", "toothpaste_04", "spoon_04", "glue_01", "marker_01", "razor_01", "pan_04", "clip_01"]
    scenes = []
    for _ in range(225):
        k = int(rng.integers(1, 6))
        scenes.append([(str(n), float(rng.uniform(20, 90))) for n in rng.choice(names, k, replace=False)])
    ds = make_dataset(rng, scenes, "category")
    trials, lines, results = make_predictions(rng, ds, "category")
    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / "annotations.json").write_text(json.dumps(ds, separators=(",", ":")))
    with open(out / "predictions.jsonl", "w") as f:
        for r in lines:
            f.write(json.dumps(r, separators=(",", ":")) + "\n")
    t = time.perf_counter()
    stats = coco_stats(ds, results, [im["id"] for im in ds["images"]], False)
    dt = time.perf_counter() - t
    print(f"bench: {len(ds['images'])} scenes, {len(trials)} trials, {len(results)} segments", file=sys.stderr)
    print(f"bench: pycocotools COCOeval segm (class-agnostic, all scenes) {dt:.2f} s, AP {stats[0]:.6f}",
          file=sys.stderr)


if __name__ == "__main__":
    import sys
    if len(sys.argv) == 3 and sys.argv[1] == "--bench":
        bench(sys.argv[2])
    else:
        main()
