"""Writes the golden fixtures of tog-kernels under tests/fixtures/kernels/.

    python tools/parity/kernels.py            # from the repository root

Each part lives in its own module; this script runs them all.
"""
import importlib
import pathlib
import sys

HERE = pathlib.Path(__file__).resolve().parent
ROOT = HERE.parent.parent
OUT = ROOT / "tests" / "fixtures" / "kernels"

PARTS = ["kernels_masks", "kernels_geom"]

if __name__ == "__main__":
    sys.path.insert(0, str(HERE))
    OUT.mkdir(parents=True, exist_ok=True)
    for name in PARTS:
        mod = importlib.import_module(name)
        mod.generate(OUT)
        print(f"{name}: done")
