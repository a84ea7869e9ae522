"""resnet: torchvision ResNet (N-net embeddings, classifier) stage by stage.

The network is torchvision's own `ResNet` with `BasicBlock` / `Bottleneck`
(stage widths other than 64/128/256/512 through a `_make_layer` override, for
tog's narrow test networks), loaded strictly from the checkpoint: torchvision
names, or os_tog's N-net names (`module.feature_extractor.model.{0,1,4,5,6,7}.`,
renamed as tog's `KeyMap::os_tog_nnet` does). The head is read when the
checkpoint has `fc.weight` (the classifier), else the network is headless
(N-net).

Each image is the network's input as it is (what tog's pipeline hands to the
recognizer: the 256x256 masked, cropped, padded segment or the resized
reference) and runs as a batch of one, preprocessed as os_tog does:
`Normalize(NORM_MEAN, NORM_STD)(ToTensor()(img))`. Taps per image `i`
(`image<i>.` prefix): input, stem.conv_bn_relu, stem.maxpool, layer1..layer4
(NCHW), pooled ([1, C5], flatten(avgpool)), embedding (F.normalize(pooled,
p=2), os_tog's FeatureExtractor), and with a head logits (fc) and
probabilities (softmax).

Unless --no-noise-floor, the network runs a second time in float64 (weights
converted, the input computed in float64 from the same uint8 image) and each
tap's max |f32 − f64| is stored as `floor.<tap>`; every tap has one (a
classifier's rows are the image's, one to one).
"""

import json

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F
import torchvision.transforms as T
from torchvision.models.resnet import BasicBlock, Bottleneck, ResNet

from taps import common
from taps.common import noise_floors, read_images, write_reference
from taps.common import load_state_dict as common_load_state_dict

NORM_MEAN = (0.485, 0.456, 0.406)  # os_tog/config.py OSTOGConfig.NORM_MEAN (ImageNet)
NORM_STD = (0.229, 0.224, 0.225)

PRESETS = {
    "resnet18": ("basic", [2, 2, 2, 2]),
    "resnet34": ("basic", [3, 4, 6, 3]),
    "resnet50": ("bottleneck", [3, 4, 6, 3]),
    "resnet101": ("bottleneck", [3, 4, 23, 3]),
}

# os_tog/model.py: DataParallel(TripletModel(FeatureExtractor)), children()[:-1] of a torchvision ResNet
OS_TOG_CHILDREN = {"0": "conv1", "1": "bn1", "4": "layer1", "5": "layer2", "6": "layer3", "7": "layer4"}


def add_arguments(p):
    p.add_argument("--arch", default="resnet50", choices=sorted(PRESETS),
                   help="torchvision architecture when --config is not given (default resnet50)")
    p.add_argument("--config", default=None,
                   help="tog's ResNetConfig JSON (block, layers, widths, stem_width, width_per_group, "
                        "num_classes, bn_eps) instead of --arch")


def to_tensor(img, dtype=torch.float32):
    """torchvision's ToTensor of a uint8 [H, W, 3] image ([3, H, W] in [0, 1],
    the same operations: uint8 -> `dtype`, / 255) in `dtype`."""
    return torch.from_numpy(np.ascontiguousarray(img.transpose(2, 0, 1))).to(dtype).div(255)


def load_state_dict(paths):
    return {rename(k): v for k, v in common_load_state_dict(paths).items()}


def rename(k):
    """tog's KeyMap::os_tog_nnet: strip `module.`, map os_tog's Sequential children to torchvision names."""
    if k.startswith("module."):
        k = k[len("module."):]
    if k.startswith("feature_extractor.model."):
        rest = k[len("feature_extractor.model."):]
        idx, _, tail = rest.partition(".")
        if idx in OS_TOG_CHILDREN:
            k = f"{OS_TOG_CHILDREN[idx]}.{tail}"
    return k


class ConfigResNet(ResNet):
    """torchvision's ResNet whose stage `planes` are the config's widths."""

    def __init__(self, block, layers, widths, **kw):
        self._widths = {64: widths[0], 128: widths[1], 256: widths[2], 512: widths[3]}
        super().__init__(block, layers, **kw)

    def _make_layer(self, block, planes, blocks, stride=1, dilate=False):
        return super()._make_layer(block, self._widths[planes], blocks, stride, dilate)


def build(cfg):
    block = {"basic": BasicBlock, "bottleneck": Bottleneck}[cfg["block"]]
    if cfg.get("stem_width", 64) != 64:
        raise SystemExit("torchvision's ResNet has a 64-channel stem; stem_width must be 64")
    model = ConfigResNet(block, list(cfg["layers"]), cfg["widths"], width_per_group=cfg["width_per_group"])
    if cfg.get("num_classes") is None:
        del model.fc
    else:
        model.fc = nn.Linear(cfg["widths"][3] * block.expansion, cfg["num_classes"])
    for m in model.modules():
        if isinstance(m, nn.BatchNorm2d):
            m.eps = cfg.get("bn_eps", 1e-5)
    return model


def run(args):
    sd = load_state_dict(args.weights)
    classes = sd["fc.weight"].shape[0] if "fc.weight" in sd else None
    if args.config:
        with open(args.config) as f:
            cfg = json.load(f)
    else:
        block, layers = PRESETS[args.arch]
        cfg = {"block": block, "layers": layers, "widths": [64, 128, 256, 512], "stem_width": 64,
               "width_per_group": 64, "num_classes": classes, "bn_eps": 1e-5}
    cfg.setdefault("widths", [64, 128, 256, 512])
    cfg.setdefault("stem_width", 64)
    cfg.setdefault("width_per_group", 64)
    cfg.setdefault("num_classes", None)
    cfg.setdefault("bn_eps", 1e-5)
    if cfg["num_classes"] is None:
        sd = {k: v for k, v in sd.items() if not k.startswith("fc.")}
    model = build(cfg)
    missing, unexpected = model.load_state_dict(sd, strict=False)
    if missing or unexpected:
        raise SystemExit(f"the checkpoint does not match the network {cfg}: missing {missing[:8]}, "
                         f"unexpected {unexpected[:8]}")
    model.eval()

    if not args.image:
        raise SystemExit("give the images to run on with --image")
    images = read_images(args.image)
    normalize = T.Normalize(NORM_MEAN, NORM_STD)

    def all_taps(dtype):
        """The taps of every image with the network and input in `dtype`."""
        taps = []
        with torch.no_grad():
            for i, img in enumerate(images):
                p = f"image{i}."
                x = normalize(to_tensor(img, dtype))[None]
                taps.append((p + "input", x))
                y = model.relu(model.bn1(model.conv1(x)))
                taps.append((p + "stem.conv_bn_relu", y))
                y = model.maxpool(y)
                taps.append((p + "stem.maxpool", y))
                for s in range(1, 5):
                    y = getattr(model, f"layer{s}")(y)
                    taps.append((p + f"layer{s}", y))
                pooled = torch.flatten(model.avgpool(y), 1)
                taps.append((p + "pooled", pooled))
                taps.append((p + "embedding", F.normalize(pooled, p=2)))
                if cfg["num_classes"] is not None:
                    logits = model.fc(pooled)
                    assert torch.equal(logits, model(x))
                    taps.append((p + "logits", logits))
                    taps.append((p + "probabilities", torch.softmax(logits, dim=1)))
        return taps

    taps = all_taps(torch.float32)
    floors = None
    if common.NOISE_FLOOR:
        model.double()
        floors = noise_floors(taps, all_taps(torch.float64))
    write_reference(args.out, "resnet", images, taps, config=cfg,
                    reference="torchvision.models.resnet.ResNet (eval), input Normalize(ToTensor(img)) "
                              "with the ImageNet mean/std, one image per batch",
                    floors=floors)
