"""Writes the small synthetic demo under examples/demo/ (scene, segment masks,
reference images and masks for the knowledge base). Run from the repo root:

    python tools/demo/make_demo.py && bash examples/demo/make_kb.sh

The scene is drawn, not photographed: it exists so that `tog predict` can be
tried, and tested, on a fresh clone without any weights.
"""
import pathlib

from PIL import Image, ImageDraw

OUT = pathlib.Path(__file__).resolve().parents[2] / "examples" / "demo"
W, H = 320, 240
BG = (200, 200, 195)


def hammer(draw, ox, oy, vertical, colour_handle, colour_head, masks):
    """A hammer: handle (the `grasp` affordance) and head (`hit`)."""
    if vertical:
        handle = (ox, oy + 24, ox + 14, oy + 130)
        head = (ox - 22, oy, ox + 36, oy + 24)
    else:
        handle = (ox, oy, ox + 106, oy + 14)
        head = (ox + 106, oy - 22, ox + 130, oy + 36)
    for name, box, colour in (("grasp", handle, colour_handle), ("hit", head, colour_head)):
        draw.rectangle(box, fill=colour)
        for m in (masks["object"], masks[name]):
            ImageDraw.Draw(m).rectangle(box, fill=255)


def mug(draw, cx, cy, colour, masks):
    """A round mug seen from above: body (`contain`) and handle (`grasp`)."""
    body = (cx - 30, cy - 30, cx + 30, cy + 30)
    handle = (cx + 28, cy - 8, cx + 52, cy + 8)
    draw.rectangle(handle, fill=colour)
    draw.ellipse(body, fill=colour)
    for name, shape in (("contain", body), ("grasp", handle)):
        for m in (masks["object"], masks[name]):
            d = ImageDraw.Draw(m)
            (d.ellipse if name == "contain" else d.rectangle)(shape, fill=255)


def new_masks(names):
    return {n: Image.new("L", (W, H), 0) for n in names}


def main():
    (OUT / "segments").mkdir(parents=True, exist_ok=True)
    (OUT / "reference").mkdir(parents=True, exist_ok=True)

    # The scene: a horizontal hammer and a mug.
    scene = Image.new("RGB", (W, H), BG)
    d = ImageDraw.Draw(scene)
    hm = new_masks(["object", "grasp", "hit"])
    hammer(d, 40, 150, False, (150, 90, 40), (90, 90, 100), hm)
    mm = new_masks(["object", "contain", "grasp"])
    mug(d, 220, 80, (40, 90, 200), mm)
    scene.save(OUT / "scene.png")
    hm["object"].save(OUT / "segments" / "segment_0.png")
    mm["object"].save(OUT / "segments" / "segment_1.png")

    # Knowledge-base references: each object alone, the hammer turned 90°.
    ref = Image.new("RGB", (W, H), BG)
    rm = new_masks(["object", "grasp", "hit"])  # "hit" is drawn but not stored in the KB
    hammer(ImageDraw.Draw(ref), 150, 50, True, (150, 90, 40), (90, 90, 100), rm)
    ref.save(OUT / "reference" / "hammer_01.png")
    for k in ("object", "grasp"):
        rm[k].save(OUT / "reference" / f"hammer_01_{k}.png")

    ref = Image.new("RGB", (W, H), BG)
    rm = new_masks(["object", "contain", "grasp"])
    mug(ImageDraw.Draw(ref), 150, 120, (40, 90, 200), rm)
    ref.save(OUT / "reference" / "mug_01.png")
    for k, m in rm.items():
        m.save(OUT / "reference" / f"mug_01_{k}.png")


if __name__ == "__main__":
    main()
