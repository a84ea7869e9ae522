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

# Set by reference_taps.py (--no-noise-floor turns it off): whether the
# modules also run the reference in float64 and store, per tap, PyTorch's own
# f32 rounding error (see noise_floors).
NOISE_FLOOR = True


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


def noise_floors(taps32, taps64, exclude=()):
    """PyTorch's own f32 rounding error per tap: max |f32 − f64| of the same
    reference run in float64 (weights and inputs converted), as a dict
    name -> float. A full-size network's f32 outputs differ from its f64
    outputs by about 1e-4 of their range (more after RoIAlign or deformable
    sampling), so tog's f32 and PyTorch's f32 differ by up to about twice
    that while both are as exact as f32 allows; `tog parity` widens a tap's
    bound by 2× its floor. Taps whose f64 values do not line up with the
    f32 ones row by row (sets ordered by score: proposals, detections,
    generated masks; a different count) must be left out (`exclude`: glob
    patterns), or their floor would be the distance between different rows.
    Taps of another shape in the f64 run are left out too."""
    by64 = dict(taps64)
    floors = {}
    for name, v in taps32:
        if any(fnmatch.fnmatchcase(name, pat) for pat in exclude) or name not in by64:
            continue
        a = to_numpy(v).astype(np.float64)
        b = by64[name]
        try:
            import torch

            if isinstance(b, torch.Tensor):
                b = b.detach().cpu().double().numpy()
        except ImportError:  # pragma: no cover
            pass
        b = np.asarray(b, dtype=np.float64)
        if a.shape != b.shape or a.size == 0:
            continue
        finite = np.isfinite(a) & np.isfinite(b)
        floors[name] = float(np.abs(a[finite] - b[finite]).max()) if finite.any() else 0.0
    return floors


def write_reference(out, model, images, taps, inputs=None, config=None, reference="", metadata=None,
                    floors=None):
    """Writes the reference file `out`.

    images: list of uint8 [H, W, 3] arrays (stored as input.image.<i>);
    taps: list of (name, tensor) in the order the network computes them;
    inputs: dict name -> tensor of further inputs (points, boxes, token ids …);
    config: tog's JSON configuration (dict) of the network, or None;
    metadata: further string entries (e.g. CLIP's prompts);
    floors: dict tap name -> PyTorch's f32 rounding error (noise_floors),
    stored as `floor.<name>` f32 scalars.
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
        if floors and name in floors:
            tensors[f"floor.{name}"] = np.asarray(floors[name], dtype=np.float32).reshape(())
    meta = {"tog_parity": "1", "model": model, "taps": ",".join(order), "reference": reference,
            "noise_floor": "f64" if floors else "none"}
    if config is not None:
        meta["config"] = json.dumps(config)
    meta.update(metadata or {})
    if not order:
        raise SystemExit(f"no tap matches --taps {' '.join(KEEP or [])}; nothing written")
    save_file(tensors, out, metadata=meta)
    print(f"wrote {out}: {len(order)} taps, {len(images)} images")
