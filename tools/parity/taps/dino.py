"""dino: DINO's hub ViT patched by UCL-AffCorrs' ViTExtractor, as AffCorrs_V1 runs it.

The reference code is read from git clones at the commits tog's port follows
(--dino-git / --affcorrs-git, or $DINO_GIT / $AFFCORRS_GIT: the `.git`
directories, e.g. what `git clone --bare` gives):

  facebookresearch/dino @ 7c446df   vision_transformer.py (the torch-hub ViT)
  RPL-CS-UCL/UCL-AffCorrs @ 7ce9060 models/ (ViTExtractor at stride 4, AffCorrs_V1,
                                    get_load_shape / image_resize, CRF)

The weights (DINO's `.pth` or timm's safetensors, the same names) load
into DINO's VisionTransformer, which ViTExtractor patches. `--image SRC
[TGT]`: each image is loaded as AffCorrs does (PIL Lanczos to the load size,
ToTensor, ImageNet Normalize). With `--part MASK…` (masks of SRC) and a
target TGT, the whole AffCorrs_V1 call runs (set_source,
generate_source_clusters, set_target with `--target-mask` or the saliency,
generate_target_clusters, find_part_correspondences), its k-means started from
the first k rows (fast_pytorch_kmeans' fit_predict given `X[:k]`: a
deterministic start tog reproduces with `first_rows_init`), and the unary map
AffCorrs' `CRF` hands to the dense CRF is recorded (pydensecrf replaced by a
recorder: the CRF's output is not a tap).

Taps, per image (`source.` then `target.`): loaded, input, patch_embed, tokens,
blocks.<i> (0 … layer), key, descriptors, cls_attention, saliency; then
crf_unary.<k> per part. The saliency is extract_saliency_maps' formula
(CLS row of block `layer`'s attention, heads `saliency_heads` averaged, min-max
normalized); with block 11 and heads 0, 2, 4, 5 it is extract_saliency_maps itself.

Unless --no-noise-floor, the reference runs a second time in float64 (the
ViT converted, its input batch converted) and stores each tap's max
|f32 − f64| as `floor.<tap>`. The crf_unary taps come after k-means, where a
near tie may fall the other way: they get a floor only when the float64
run's k-means labels, target foreground and segment map equal the float32
run's.

`--config FILE`: tog's JSON {"dino": DinoConfig, "affcorrs": AffCorrsConfig}
(default: ViT-S/8 and AffCorrs' settings with first_rows_init).
"""

import json
import os
import subprocess
import sys
import tarfile
import tempfile
import types
import io

import numpy as np

from . import common
from .common import noise_floors, read_images, write_reference
from .common import load_state_dict as common_load_state_dict

DINO_COMMIT = "7c446df5b9f45747937fb0d72314eb9f7b66930a"
AFFCORRS_COMMIT = "7ce9060180f7420bb77bd4bee612cddf9d677f9b"

VIT_S8 = dict(embed_dim=384, depth=12, num_heads=6, patch_size=8, mlp_dim=1536, pos_grid=28, in_chans=3,
              layer_norm_eps=1e-6)
AFFCORRS = dict(load_size=256, stride=4, layer=11, saliency_heads=[0, 2, 4, 5], saliency_thresh=0.065,
                matching=dict(n_kq=10, n_kt=80, n_kt_bg=80, bg_sample_interval=8, temp_ts=0.02, temp_qt=0.2,
                              seed=0, first_rows_init=True),
                crf_iterations=10)


def add_arguments(p):
    p.add_argument("--dino-git", default=os.environ.get("DINO_GIT"),
                   help="git directory of a facebookresearch/dino clone (or $DINO_GIT)")
    p.add_argument("--affcorrs-git", default=os.environ.get("AFFCORRS_GIT"),
                   help="git directory of a RPL-CS-UCL/UCL-AffCorrs clone (or $AFFCORRS_GIT)")
    p.add_argument("--config", default=None, help='tog\'s JSON {"dino": …, "affcorrs": …}')
    p.add_argument("--part", nargs="*", default=[], help="part masks of the source image (PNG, nonzero = part)")
    p.add_argument("--target-mask", default=None, help="the target's foreground (PNG); default: its saliency")


def _git_files(git_dir, commit, paths, dst):
    data = subprocess.run(["git", "--git-dir", git_dir, "archive", commit, *paths], check=True,
                          capture_output=True).stdout
    with tarfile.open(fileobj=io.BytesIO(data)) as t:
        t.extractall(dst, filter="data")


def _reference(args):
    if not (args.dino_git and args.affcorrs_git):
        raise SystemExit("give --dino-git and --affcorrs-git (git directories of facebookresearch/dino and "
                         "RPL-CS-UCL/UCL-AffCorrs clones), or set $DINO_GIT and $AFFCORRS_GIT")
    tmp = tempfile.mkdtemp(prefix="dino_taps_")
    _git_files(args.dino_git, DINO_COMMIT, ["vision_transformer.py", "utils.py"], os.path.join(tmp, "dino"))
    _git_files(args.affcorrs_git, AFFCORRS_COMMIT, ["models"], os.path.join(tmp, "affcorrs"))
    # pydensecrf is not needed: its CRF output is not compared. A recorder takes
    # its place and keeps the unary energies AffCorrs' CRF() hands to it.
    unaries = []

    class DenseCRF2D:
        def __init__(self, w, h, n):
            self.shape = (n, h, w)

        def setUnaryEnergy(self, u):
            unaries.append(np.array(u, dtype=np.float32).reshape(self.shape))

        def addPairwiseGaussian(self, **_):
            pass

        def addPairwiseBilateral(self, **_):
            pass

        def inference(self, _n):
            return np.zeros((self.shape[0], self.shape[1] * self.shape[2]), np.float32)

    dcrf = types.ModuleType("pydensecrf.densecrf")
    dcrf.DenseCRF2D, dcrf.DIAG_KERNEL, dcrf.NORMALIZE_SYMMETRIC = DenseCRF2D, 0, 0
    pkg = types.ModuleType("pydensecrf")
    pkg.densecrf = dcrf
    sys.modules["pydensecrf"], sys.modules["pydensecrf.densecrf"] = pkg, dcrf
    here = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    sys.path[:] = [p for p in sys.path if os.path.abspath(p or ".") != here]  # tools/parity/kernels.py
    sys.path.insert(0, os.path.join(tmp, "affcorrs"))
    sys.path.insert(0, os.path.join(tmp, "dino"))
    import torch
    from PIL import Image

    # AffCorrs resizes with Image.ANTIALIAS, which Pillow 10 removed; it was LANCZOS.
    Image.ANTIALIAS = Image.LANCZOS
    torch.Tensor.cuda = lambda self, *a, **k: self  # a CPU run
    import fast_pytorch_kmeans

    orig = fast_pytorch_kmeans.KMeans.fit_predict

    def first_rows(self, X, centroids=None):
        return orig(self, X, centroids=X[: self.n_clusters].clone() if centroids is None else centroids)

    fast_pytorch_kmeans.KMeans.fit_predict = first_rows
    import vision_transformer
    import models.aff_corrs as ac
    from models.extractor import ViTExtractor

    return vision_transformer, ac, ViTExtractor, unaries


def _load_state_dict(paths):
    # DINO's training checkpoints hold the network under `teacher`
    sd = common_load_state_dict(paths, nested=("state_dict", "model", "teacher"))
    return {k: v.float() for k, v in sd.items()}


def _mask(path):
    from PIL import Image

    return np.asarray(Image.open(path).convert("L")) > 127


def run(args):
    import functools

    import torch
    from PIL import Image

    vt, ac, ViTExtractor, unaries = _reference(args)
    cfg = {"dino": dict(VIT_S8), "affcorrs": json.loads(json.dumps(AFFCORRS))}
    if args.config:
        with open(args.config) as f:
            given = json.load(f)
        cfg["dino"].update(given.get("dino", {}))
        m = given.get("affcorrs", {})
        cfg["affcorrs"]["matching"].update(m.pop("matching", {}))
        cfg["affcorrs"].update(m)
    d, a = cfg["dino"], cfg["affcorrs"]
    mc = a["matching"]
    if not mc["first_rows_init"]:
        raise SystemExit("the reference's k-means start at random: keep matching.first_rows_init true")
    vit = vt.VisionTransformer(img_size=[d["pos_grid"] * d["patch_size"]], patch_size=d["patch_size"],
                               in_chans=d["in_chans"], embed_dim=d["embed_dim"], depth=d["depth"],
                               num_heads=d["num_heads"], mlp_ratio=d["mlp_dim"] / d["embed_dim"], qkv_bias=True,
                               norm_layer=functools.partial(torch.nn.LayerNorm, eps=d["layer_norm_eps"]))
    missing, unexpected = vit.load_state_dict(_load_state_dict(args.weights), strict=False)
    if missing:
        raise SystemExit(f"the weights lack {len(missing)} tensors of DINO's ViT, e.g. {missing[:5]}")
    if unexpected:
        print(f"ignored {len(unexpected)} tensors, e.g. {unexpected[:5]}", file=sys.stderr)
    vit.eval()
    ext = ViTExtractor("dino_vits8", a["stride"], model=vit, device="cpu")
    m = ac.AffCorrs_V1.__new__(ac.AffCorrs_V1)
    m.args = {"model_type": "dino_vits8", "stride": a["stride"], "load_size": a["load_size"], "layer": a["layer"],
              "facet": "key", "bin": True, "elbow": 0.975, "low_res_saliency_maps": False}
    m.device = "cpu"
    m.model = ext
    from pytorch_metric_learning import distances

    m.d_fn = distances.CosineSimilarity()
    m.use_L9_corrs = False
    m.tgt_mask = None

    images = read_images(args.image)
    if not images:
        raise SystemExit("give --image SOURCE [TARGET]")
    if args.part and len(images) != 2:
        raise SystemExit("--part needs two images: the source (the parts' image) and the target")
    layer = a["layer"]
    parts = [_mask(p) for p in args.part]
    tmask = _mask(args.target_mask) if args.target_mask and len(images) > 1 else None

    # What the k-means decided (their labels, the target's segment map and
    # foreground): the crf_unary taps of two runs only line up when these agree.
    clustering = []
    kmeans = ac.get_K_means_v2

    def recording_kmeans(*args_, **kwargs):
        centroids, labels = kmeans(*args_, **kwargs)
        clustering.append(np.asarray(labels.cpu() if torch.is_tensor(labels) else labels).copy())
        return centroids, labels

    ac.get_K_means_v2 = recording_kmeans

    def compute():
        """The taps of one run of the reference (in the dtype vit and its input are in)."""
        taps = []
        clustering.clear()

        def features(prefix, loaded, batch, descs):
            grabbed = {}
            hooks = [vit.patch_embed.register_forward_hook(lambda _m, _i, o: grabbed.__setitem__("patch_embed", o)),
                     vit.pos_drop.register_forward_hook(lambda _m, _i, o: grabbed.__setitem__("tokens", o))]
            for i in range(layer + 1):
                hooks.append(vit.blocks[i].register_forward_hook(
                    lambda _m, _i, o, i=i: grabbed.__setitem__(f"blocks.{i}", o)))
            with torch.no_grad():
                key = ext._extract_features(batch, [layer], "key")[0]
            for h in hooks:
                h.remove()
            with torch.no_grad():
                attn = ext._extract_features(batch, [layer], "attn")[0]
                if layer == 11 and a["saliency_heads"] == [0, 2, 4, 5] and d["depth"] == 12:
                    sal = ext.extract_saliency_maps(batch)
                else:  # extract_saliency_maps' formula, for another block or heads
                    c = attn[:, a["saliency_heads"], 0, 1:].mean(dim=1)
                    sal = (c - c.min(dim=1)[0]) / (c.max(dim=1)[0] - c.min(dim=1)[0])
            taps.append((f"{prefix}loaded", np.asarray(loaded, dtype=np.float32)))
            taps.append((f"{prefix}input", batch))
            taps.append((f"{prefix}patch_embed", grabbed["patch_embed"]))
            taps.append((f"{prefix}tokens", grabbed["tokens"]))
            for i in range(layer + 1):
                taps.append((f"{prefix}blocks.{i}", grabbed[f"blocks.{i}"]))
            taps.append((f"{prefix}key", key))
            taps.append((f"{prefix}descriptors", descs))
            taps.append((f"{prefix}cls_attention", attn[:, :, 0, :]))
            taps.append((f"{prefix}saliency", sal))

        src = Image.fromarray(images[0])
        m.set_source(src, [p.copy() for p in parts] if parts else [])
        features("source.", m.src_img_resized, m.src_img_batch, m.src_descs)
        if len(images) > 1:
            tgt = Image.fromarray(images[1])
            if parts:
                m.generate_source_clusters(N_Kq=mc["n_kq"])
            m.set_target(tgt, None if tmask is None else tmask.copy())
            features("target.", m.tgt_img_resized, m.tgt_img_batch, m.tgt_descs)
            if parts:
                m.generate_target_clusters(N_Kt=mc["n_kt"], N_Kt_bg=mc["n_kt_bg"])
                clustering.append(np.asarray(m.tgt_saliency_mask).copy())
                clustering.append(np.asarray(m.K_target_mapped).copy())
                unaries.clear()
                m.find_part_correspondences(temp_ts=mc["temp_ts"], temp_qt=mc["temp_qt"])
                for k, u in enumerate(unaries):
                    taps.append((f"crf_unary.{k}", u))
        return taps, [c.copy() for c in clustering]

    taps, clusters32 = compute()
    floors = None
    if common.NOISE_FLOOR:
        # float64: the ViT converted, its input the f32 batch converted
        # (AffCorrs' own code keeps the log-binned descriptors and what
        # follows them, k-means included, in float32).
        vit.double()
        prep = ext.preprocess_image
        ext.preprocess_image = lambda *a_, **k_: (lambda r: (r[0].double(), *r[1:]))(prep(*a_, **k_))
        try:
            taps64, clusters64 = compute()
        finally:
            ext.preprocess_image = prep
        same = len(clusters32) == len(clusters64) and all(
            x.shape == y.shape and np.array_equal(x, y) for x, y in zip(clusters32, clusters64))
        if not same:
            print("the float64 run's k-means clusters differ from the float32 run's: "
                  "no noise floor for the crf_unary taps", file=sys.stderr)
        floors = noise_floors(taps, taps64, exclude=[] if same else ["crf_unary.*"])
    inputs = {}
    if tmask is not None:
        inputs["target_mask"] = tmask.astype(np.uint8)
    for k, p in enumerate(parts):
        inputs[f"part.{k}"] = p.astype(np.uint8)
    write_reference(args.out, "dino", images, taps, inputs=inputs, config=cfg,
                    reference=f"facebookresearch/dino@{DINO_COMMIT[:7]} ViT + UCL-AffCorrs@{AFFCORRS_COMMIT[:7]} "
                              f"ViTExtractor/AffCorrs_V1 (k-means from the first rows), torch {torch.__version__}",
                    floors=floors)
