"""Reference taps for `tog parity`: runs a network's reference implementation
(segment-anything, transformers CLIP, DINO through AffCorrs' extractor,
torchvision ResNet / Mask R-CNN, the mmrotate S²A-Net port in s2anet.py) with
the user's weights on the user's images, with the reference's own
preprocessing, and writes every intermediate output `tog parity` compares.

    .venv/bin/python tools/parity/reference_taps.py MODEL --weights FILE \
        --image IMG [IMG …] --out ref.safetensors [model options]
    tog parity MODEL --weights FILE --reference ref.safetensors

MODEL: sam, clip, dino, resnet, maskrcnn, s2anet. `--help` after MODEL lists
that model's options (its configuration, prompts, …).
"""

import argparse
import importlib
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

MODELS = ["sam", "clip", "dino", "resnet", "maskrcnn", "s2anet"]


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="model", required=True)
    for name in MODELS:
        mod = importlib.import_module(f"taps.{name}")
        sp = sub.add_parser(name, help=mod.__doc__.splitlines()[0] if mod.__doc__ else name)
        sp.add_argument("--weights", nargs="+", required=True, help="checkpoint file(s)")
        sp.add_argument("--image", nargs="+", default=[], help="images to run on")
        sp.add_argument("--out", required=True, help="reference file to write (safetensors)")
        sp.add_argument(
            "--taps",
            nargs="+",
            metavar="GLOB",
            help="keep only the taps matching these patterns (e.g. 'image0.layer*'): real-size "
            "references are large; tog parity lists the others as 'no reference'",
        )
        sp.add_argument(
            "--no-noise-floor",
            action="store_true",
            help="do not run the reference again in float64 to store its own f32 rounding "
            "error per tap (tog parity then applies the bare tiers)",
        )
        mod.add_arguments(sp)
        sp.set_defaults(run=mod.run)
    args = p.parse_args(argv)
    from taps import common

    common.KEEP = args.taps
    common.NOISE_FLOOR = not args.no_noise_floor
    import torch

    torch.manual_seed(0)
    torch.set_num_threads(max(1, min(4, os.cpu_count() or 1)))
    args.run(args)


if __name__ == "__main__":
    main()
