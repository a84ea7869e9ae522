"""Writes a tiny TD-TOG-style reference split under tests/fixtures/kb/td_tog_mini/.

    .venv/bin/python tools/parity/kb.py      # from the repository root

The annotation JSON uses every segmentation form the loader accepts
(polygons with several parts, compressed-string RLE, uncompressed counts);
`expected.json` records, for every annotation, the object and affordance
masks as pycocotools decodes them (`COCO.annToMask`), re-encoded as
compressed RLE strings, with their areas. Deterministic (seeded).
"""
import json
import pathlib

import numpy as np
from PIL import Image
from pycocotools import mask as mask_utils
from pycocotools.coco import COCO

ROOT = pathlib.Path(__file__).resolve().parent.parent.parent
OUT = ROOT / "tests" / "fixtures" / "kb" / "td_tog_mini"
W, H = 40, 30


def compressed(m):
    rle = mask_utils.encode(np.asfortranarray(m.astype(np.uint8)))
    return rle["counts"].decode("ascii")


def main():
    rng = np.random.default_rng(7)
    (OUT / "images").mkdir(parents=True, exist_ok=True)
    images, annotations = [], []
    cats = [
        {"id": 1, "name": "hammer_01", "supercategory": "hammer", "description": "a hammer with a wooden handle"},
        {"id": 2, "name": "mug_03", "supercategory": 2},
        {"id": 3, "name": "pizza_cutter_02", "supercategory": "pizza cutter"},
    ]
    # Object 1: two-part polygon object, polygon affordance.
    obj1 = [[3.5, 4.2, 3.5, 20.7, 12.3, 20.7, 12.3, 4.2], [12.0, 9.0, 30.6, 9.0, 30.6, 15.4, 12.0, 15.4]]
    aff1 = [[3.0, 4.0, 3.0, 21.0, 12.6, 21.0, 12.6, 4.0]]
    # Object 2: a random blob as compressed RLE, affordance as uncompressed counts.
    yy, xx = np.mgrid[0:H, 0:W]
    blob = ((xx - 20) ** 2 / 120.0 + (yy - 15) ** 2 / 60.0 + rng.normal(0, 0.08, (H, W))) < 1.0
    handle = blob & (xx < 16)
    enc_handle = mask_utils.encode(np.asfortranarray(handle.astype(np.uint8)))
    runs, last, n = [], 0, 0
    for v in handle.flatten(order="F"):
        if v != last:
            runs.append(n)
            n, last = 0, v
        n += 1
    runs.append(n)
    # Object 3: a triangle polygon; its affordance a compressed RLE of the same size.
    obj3 = [[5.0, 25.0, 35.0, 25.0, 20.0, 3.0]]
    tri = mask_utils.decode(mask_utils.frPyObjects(obj3, H, W)).max(axis=2).astype(bool)
    blade = tri & (yy > 15)
    segs = [
        (obj1, [(1, aff1)], [[8.0, 12.0, 10.0, 4.0, 1.2]]),
        ({"size": [H, W], "counts": compressed(blob)}, [(1, {"size": [H, W], "counts": runs}), (2, {"size": [H, W], "counts": compressed(blob & ~handle)})], [[10.0, 15.0, 8.0, 3.0, -0.3]]),
        (obj3, [(1, {"size": [H, W], "counts": compressed(tri & ~blade)}), (3, {"size": [H, W], "counts": compressed(blade)})], []),
    ]
    for i, (seg, affs, grasps) in enumerate(segs, start=1):
        name = cats[i - 1]["name"]
        img = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
        Image.fromarray(img).save(OUT / "images" / f"{name}.png")
        images.append({"id": i, "width": W, "height": H, "file_name": f"{name}.png", "depth_name": f"{name}_depth.png"})
        annotations.append({
            "id": i, "image_id": i, "category_id": i, "iscrowd": 0, "bbox": [0, 0, 0, 0], "area": 0,
            "segmentation": seg,
            "affordances": [{"aff_id": a, "segmentation": s} for a, s in affs],
            "grasps": grasps, "grasps_id": list(range(len(grasps))),
        })
    data = {
        "info": {"year": 2024, "version": "mini", "description": "tog fixture", "url": ""},
        "images": images, "annotations": annotations, "categories": cats,
        "super_categories": [{"id": 2, "name": "mug"}],
        "affordances": [{"id": 1, "name": "grasp"}, {"id": 2, "name": "contain"}, {"id": 3, "name": "cut"}],
    }
    (OUT / "reference.json").write_text(json.dumps(data, indent=1))

    coco = COCO(str(OUT / "reference.json"))
    aff_names = {a["id"]: a["name"] for a in data["affordances"]}
    expected = {}
    for ann in data["annotations"]:
        key = cats[ann["category_id"] - 1]["name"]
        m = coco.annToMask(ann)
        affs = {}
        for a in ann["affordances"]:
            am = coco.annToMask({"segmentation": a["segmentation"], "image_id": ann["image_id"]})
            affs[aff_names[a["aff_id"]]] = {"counts": compressed(am), "area": int(am.sum())}
        expected[key] = {"mask": {"counts": compressed(m), "area": int(m.sum())}, "affordances": affs,
                         "height": H, "width": W}
    (OUT / "expected.json").write_text(json.dumps(expected, indent=1, sort_keys=True))


if __name__ == "__main__":
    main()
