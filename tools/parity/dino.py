"""Generate the DINO ViT parity fixtures under tests/fixtures/dino/.

Run from the repository root:  .venv/bin/python tools/parity/dino.py
(timings against timm: tools/bench/dino_vs_timm.sh).

The reference is the code AffCorrs runs, at pinned commits, read from git
clones (--dino-git / --affcorrs-git, or $DINO_GIT / $AFFCORRS_GIT, pointing
at the `.git` directories):

  facebookresearch/dino @ 7c446df  vision_transformer.py (the torch-hub model
                                    `dino_vits8` that AffCorrs loads), utils.py
  RPL-CS-UCL/UCL-AffCorrs @ 7ce9060 models/extractor.py (`ViTExtractor`:
                                    stride-4 patch conv, `_fix_pos_enc`,
                                    q/k/v/attn/token hooks)

and timm (pinned in requirements.txt) for the checkpoint naming
(`timm/vit_small_patch8_224.dino`) and the default stride-8 forward.

A tiny timm `VisionTransformer` (patch 8, 224² → pos grid 28, width 32,
depth 4, 4 heads, LayerNorm eps 1e-6) gets every parameter randomised (norms
and biases too) and rounded to f16, so the f16 files below hold the exact
values both sides compute with (in f32). Its state dict loads strictly into
the DINO hub model, which `ViTExtractor(model=…, stride=4)` patches as
AffCorrs does. Inputs are f16-rounded too. Files:

  model.safetensors   timm state dict (f16)
  model.pth           the same tensors via torch.save (torch-hub naming check)
  io.safetensors      inputs and expected outputs (f32), keys `<case>.<what>`
  config.json         the tiny config and the cases
"""
import argparse
import json
import math
import os
import subprocess
import sys
import tempfile

import torch
from safetensors.torch import save_file

OUT = "tests/fixtures/dino"
SEED = 11
DINO_COMMIT = "7c446df5b9f45747937fb0d72314eb9f7b66930a"
AFFCORRS_COMMIT = "7ce9060180f7420bb77bd4bee612cddf9d677f9b"
CFG = dict(patch=8, img=224, dim=32, depth=4, heads=4, mlp_ratio=4, eps=1e-6)
TAP = 2  # tapped block; block 3 exists so the early stop is exercised

# (name, (H, W), stride, what to store)
CASES = [
    ("a", (64, 88), 4, ["query", "key", "value", "token", "cls", "token0"]),
    ("b", (72, 56), 4, ["key", "token", "cls"]),
    ("c", (40, 32), 4, ["key", "token", "attn"]),
    ("sq", (116, 116), 4, ["cls"]),  # grid 28 = G and H == W: pos_embed used as is
    ("wide", (116, 117), 4, ["cls"]),  # grid 28x28 but H != W: still interpolated (scale 28.1/28)
    ("a8", (64, 88), 8, ["features"]),  # stride 8: the hub model's own interpolation
]


def git_show(git_dir, commit, path, dst):
    data = subprocess.run(
        ["git", "--git-dir", git_dir, "show", f"{commit}:{path}"], check=True, capture_output=True
    ).stdout
    with open(dst, "wb") as f:
        f.write(data)


def reference_modules(dino_git, affcorrs_git):
    tmp = tempfile.mkdtemp(prefix="dino_ref_")
    git_show(dino_git, DINO_COMMIT, "vision_transformer.py", os.path.join(tmp, "vision_transformer.py"))
    git_show(dino_git, DINO_COMMIT, "utils.py", os.path.join(tmp, "utils.py"))
    git_show(affcorrs_git, AFFCORRS_COMMIT, "models/extractor.py", os.path.join(tmp, "extractor.py"))
    sys.path.insert(0, tmp)
    import extractor  # noqa: E402
    import vision_transformer  # noqa: E402

    return vision_transformer, extractor


def tiny_timm(seed):
    import timm.models.vision_transformer as tv

    torch.manual_seed(seed)
    m = tv.VisionTransformer(
        img_size=CFG["img"], patch_size=CFG["patch"], embed_dim=CFG["dim"], depth=CFG["depth"],
        num_heads=CFG["heads"], mlp_ratio=CFG["mlp_ratio"], qkv_bias=True, num_classes=0,
        global_pool="token",
    )
    with torch.no_grad():
        for name, p in m.named_parameters():
            if name.endswith("norm1.weight") or name.endswith("norm2.weight") or name == "norm.weight":
                v = 1.0 + 0.3 * torch.randn_like(p)
            elif name in ("pos_embed", "cls_token"):
                v = 0.5 * torch.randn_like(p)
            elif p.dim() >= 2:
                fan_in = p[0].numel()
                v = torch.randn_like(p) * (1.2 / math.sqrt(fan_in))
            else:
                v = 0.2 * torch.randn_like(p)
            p.copy_(v.half().float())
    return m.eval()


def dino_from_timm(vt, timm_model):
    from functools import partial

    d = vt.VisionTransformer(
        patch_size=CFG["patch"], embed_dim=CFG["dim"], depth=CFG["depth"], num_heads=CFG["heads"],
        mlp_ratio=CFG["mlp_ratio"], qkv_bias=True, norm_layer=partial(torch.nn.LayerNorm, eps=CFG["eps"]),
    )
    d.load_state_dict(timm_model.state_dict(), strict=True)
    return d.eval()


def extract(ex_mod, dino_model, stride, x, facet, layer):
    e = ex_mod.ViTExtractor(model_type="dino_vits8", stride=stride, model=dino_model, device="cpu")
    with torch.no_grad():
        return e._extract_features(x, [layer], facet)[0]


def generate(args):
    vt, ex = reference_modules(args.dino_git, args.affcorrs_git)
    tm = tiny_timm(SEED)
    sd = {k: v.half().contiguous() for k, v in tm.state_dict().items()}
    os.makedirs(OUT, exist_ok=True)
    save_file(sd, os.path.join(OUT, "model.safetensors"))
    torch.save(sd, os.path.join(OUT, "model.pth"))

    gen = torch.Generator().manual_seed(SEED + 1)
    io = {}
    for name, (h, w), stride, what in CASES:
        x = torch.randn(1, 3, h, w, generator=gen).half().float()
        io[f"{name}.input"] = x.half()
        # A fresh hub model per case: ViTExtractor patches the model in place.
        dm = dino_from_timm(vt, tm)
        for item in what:
            if item in ("query", "key", "value"):
                out = extract(ex, dm, stride, x, item, TAP)  # (B, heads, T, hd)
            elif item == "token":
                out = extract(ex, dm, stride, x, "token", TAP)  # (B, T, D)
            elif item == "token0":
                out = extract(ex, dm, stride, x, "token", 0)
            elif item == "cls":
                out = extract(ex, dm, stride, x, "attn", TAP)[:, :, 0, :]  # (B, heads, T)
            elif item == "attn":
                out = extract(ex, dm, stride, x, "attn", TAP)  # (B, heads, T, T)
            elif item == "features":
                with torch.no_grad():
                    e = ex.ViTExtractor(model_type="dino_vits8", stride=stride, model=dm, device="cpu")
                    t = e.model.prepare_tokens(x)
                    for blk in e.model.blocks:
                        t = blk(t)
                    out = e.model.norm(t)
            io[f"{name}.{item}"] = out.float().contiguous()
    # Default stride-8 forward of timm itself at its native 224²: the input is a 112² image
    # nearest-upsampled x2 (stored small, rebuilt in Rust).
    small = torch.randn(1, 3, 112, 112, generator=gen).half().float()
    big = small.repeat_interleave(2, dim=2).repeat_interleave(2, dim=3)
    with torch.no_grad():
        io["timm224.input_half_res"] = small.half()
        io["timm224.features"] = tm.forward_features(big).float().contiguous()
    save_file(io, os.path.join(OUT, "io.safetensors"))
    with open(os.path.join(OUT, "config.json"), "w") as f:
        json.dump(
            dict(
                config=CFG, tap_block=TAP, seed=SEED,
                cases=[dict(name=n, size=list(s), stride=st, stored=wh) for n, s, st, wh in CASES],
                reference=dict(dino=DINO_COMMIT, affcorrs=AFFCORRS_COMMIT, timm=__import__("timm").__version__,
                               torch=torch.__version__),
                command=".venv/bin/python tools/parity/dino.py",
            ),
            f, indent=1,
        )
    for k, v in io.items():
        print(k, tuple(v.shape))


if __name__ == "__main__":
    p = argparse.ArgumentParser()
    p.add_argument("--dino-git", default=os.environ.get("DINO_GIT"),
                   help="git directory of a facebookresearch/dino clone (or $DINO_GIT)")
    p.add_argument("--affcorrs-git", default=os.environ.get("AFFCORRS_GIT"),
                   help="git directory of a RPL-CS-UCL/UCL-AffCorrs clone (or $AFFCORRS_GIT)")
    a = p.parse_args()
    if not (a.dino_git and a.affcorrs_git):
        raise SystemExit("give --dino-git and --affcorrs-git (git directories of the two reference clones)")
    generate(a)
