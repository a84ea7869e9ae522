"""Fixtures for tog-engine's crop/pad and RGB rotation, from the real libraries.

Run from the repository root:

    .venv/bin/python tools/parity/engine.py

Writes tests/fixtures/engine/pil_parity.json:

- ``pad``: for crops of several sizes, the pad amounts of os_tog's
  ``pad_PIL_image`` rule (``(ds - w) // 2``, one more on the left/top when
  odd) applied with the real ``torchvision.transforms.Pad`` on a PIL image
  carrying marker pixels at the crop's (0, 0), (w-1, h-1) and
  (w//2, h//2); recorded is where torchvision actually put the markers (or that they were cropped
  away) and the output size. Includes crops larger than ``ds`` (negative
  padding, which torchvision turns into a centre crop).
- ``rotate``: seeded random RGB images rotated with ``PIL.Image.rotate``
  (nearest, expand=False) by several angles; raw bytes before and after.
"""

import json
import os

import numpy as np
import torchvision
from PIL import Image

OUT = os.path.join("tests", "fixtures", "engine", "pil_parity.json")


def pad_amounts(w, h, ds):
    l = r = (ds - w) // 2
    t = b = (ds - h) // 2
    if (ds - w) % 2 != 0:
        l = (ds - w) // 2 + 1
    if (ds - h) % 2 != 0:
        t = (ds - h) // 2 + 1
    return l, t, r, b


def find(arr, value):
    ys, xs = np.nonzero(np.all(arr == value, axis=-1))
    return [int(xs[0]), int(ys[0])] if len(xs) else None


def pad_case(w, h, ds):
    a = np.full((h, w, 3), 10, np.uint8)
    a[0, 0] = (255, 0, 0)
    a[h - 1, w - 1] = (0, 255, 0)
    a[h // 2, w // 2] = (0, 0, 255)
    l, t, r, b = pad_amounts(w, h, ds)
    out = np.array(torchvision.transforms.Pad((l, t, r, b))(Image.fromarray(a)))
    return {
        "w": w,
        "h": h,
        "ds": ds,
        "out_w": int(out.shape[1]),
        "out_h": int(out.shape[0]),
        "first": find(out, (255, 0, 0)),
        "last": find(out, (0, 255, 0)),
        "mid": find(out, (0, 0, 255)),
    }


def main():
    rng = np.random.default_rng(20261214)
    pads = [
        pad_case(w, h, ds)
        for (w, h, ds) in [
            (5, 6, 256), (256, 1, 256), (100, 51, 300), (120, 50, 256),
            (255, 254, 256), (301, 120, 256), (401, 181, 256), (257, 300, 256),
        ]
    ]
    rot = []
    for (w, h) in [(16, 16), (15, 11), (20, 13)]:
        img = rng.integers(0, 256, size=(h, w, 3), dtype=np.uint8)
        for angle in [0, 30, 45, 90, 135, 180, 225, 270, 315]:
            out = np.array(Image.fromarray(img).rotate(angle))
            rot.append({
                "w": w, "h": h, "angle": angle,
                "src": img.reshape(-1).tolist(), "dst": out.reshape(-1).tolist(),
            })
    os.makedirs(os.path.dirname(OUT), exist_ok=True)
    with open(OUT, "w") as f:
        json.dump({"generator": "tools/parity/engine.py", "pad": pads, "rotate": rot}, f)
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
