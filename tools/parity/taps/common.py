"""What every reference-taps module shares: reading images, writing the file.

A reference file is safetensors with metadata `tog_parity`="1", `model`,
optionally `config` (tog's JSON configuration of the network) and
`reference` (what produced it, in words); tensors `input.<name>` (what the
network ran on; `input.image.<i>` u8 [H, W, 3] RGB) and `tap.<name>`
(the reference's intermediate outputs, in the layout tog's taps use: NCHW
for PyTorch convolution maps, as the reference computes them).
"""

import fnmatch
import json

import numpy as np
from PIL import Image
from safetensors.numpy import save_file


# Set by reference_taps.py from --taps: glob patterns of the taps to keep
# (None keeps all). Real-size references are large (a Mask R-CNN image's
# pasted mask probabilities alone are hundreds of MB); keeping a few stages
# makes a small file, and `tog parity` lists the others as "no reference".
KEEP = None


def kept(name):
    """Whether the tap `name` is written (see KEEP)."""
    return KEEP is None or any(fnmatch.fnmatchcase(name, pat) for pat in KEEP)


def load_state_dict(paths, weights_only=True, nested=("state_dict", "model")):
    """The tensors of one checkpoint spread over `paths` (safetensors, or
    torch.save files: a state dict, or one under `state_dict` / `model` as
    training scripts save it; `nested` names those keys), merged into one
    name -> tensor dict.
    `weights_only=False` for checkpoints that pickle other objects beside
    the tensors (mmcv's `meta`); only tensors are kept."""
    import torch
    from safetensors.torch import load_file

    sd = {}
    for path in paths:
        if str(path).endswith(".safetensors"):
            part = load_file(path)
        else:
            part = torch.load(path, map_location="cpu", weights_only=weights_only)
            for key in nested:
                if isinstance(part, dict) and isinstance(part.get(key), dict):
                    part = part[key]
                    break
        if not isinstance(part, dict):
            raise SystemExit(f"{path}: not a state dict (a flat name -> tensor mapping)")
        sd.update({k: v for k, v in part.items() if isinstance(v, torch.Tensor)})
    return sd


def read_images(paths):
    """RGB uint8 arrays [H, W, 3] of the given image files (PIL, as tog's reader)."""
    return [np.asarray(Image.open(p).convert("RGB"), dtype=np.uint8).copy() for p in paths]


def to_numpy(x):
    """A torch tensor or array as a contiguous numpy array (float tensors as float32)."""
    try:
        import torch

        if isinstance(x, torch.Tensor):
            x = x.detach().cpu()
            if x.is_floating_point():
                x = x.float()
            x = x.numpy()
    except ImportError:  # pragma: no cover
        pass
    x = np.asarray(x)
    if x.dtype == np.float64:
        x = x.astype(np.float32)
    if x.dtype == np.bool_:
        x = x.astype(np.uint8)
    return np.ascontiguousarray(x)


def write_reference(out, model, images, taps, inputs=None, config=None, reference="", metadata=None):
    """Writes the reference file `out`.

    images: list of uint8 [H, W, 3] arrays (stored as input.image.<i>);
    taps: list of (name, tensor) in the order the network computes them;
    inputs: dict name -> tensor of further inputs (points, boxes, token ids …);
    config: tog's JSON configuration (dict) of the network, or None;
    metadata: further string entries (e.g. CLIP's prompts).
    """
    tensors = {}
    for i, img in enumerate(images):
        tensors[f"input.image.{i}"] = np.ascontiguousarray(img, dtype=np.uint8)
    for name, v in (inputs or {}).items():
        tensors[f"input.{name}"] = to_numpy(v)
    order = []
    for name, v in taps:
        if not kept(name):
            continue
        key = f"tap.{name}"
        if key in tensors:
            raise ValueError(f"tap {name} written twice")
        tensors[key] = to_numpy(v)
        order.append(name)
    meta = {"tog_parity": "1", "model": model, "taps": ",".join(order), "reference": reference}
    if config is not None:
        meta["config"] = json.dumps(config)
    meta.update(metadata or {})
    if not order:
        raise SystemExit(f"no tap matches --taps {' '.join(KEEP or [])}; nothing written")
    save_file(tensors, out, metadata=meta)
    print(f"wrote {out}: {len(order)} taps, {len(images)} images")
