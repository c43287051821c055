"""Perceptual loss on VGG-19 features (the LVSM/LARM RGB term's second half), on one
of two networks (`NETWORKS`, ``loss.perceptual_net``):

* ``crn`` (artgen's default): torchvision's VGG-19 ``features`` (max pooling), the
  weighted L1 distance of the ReLU outputs of conv1_2, conv2_2, conv3_2, conv4_2 and
  conv5_2 (Chen & Koltun's cascaded refinement networks, as LVSM uses), on
  ImageNet-normalised inputs;
* ``larm`` (LARM's released ``model/loss_mask.py``): VGG-19 with average pooling, taps
  after pool1..pool4 and relu5_4 weighted 1, 1/2.6, 1/4.8, 1/3.7 and 10/1.5, plus the
  pixels' own L1, on 0-255 inputs less the MatConvNet mean, all over 255.

Both are built here layer for layer. Weights come from a user's file: MatConvNet's
``imagenet-vgg-verydeep-19.mat`` (LARM's own; read as data by scipy, never run) or
torchvision's ``vgg19-dcbb9e9d.pth`` (any state dict with ``features.N.*`` or ``N.*``
keys; on the ``larm`` network said as such, since LARM's weights are MatConvNet's).
ImageNet weights cannot be downloaded on every machine. Without a weights file the
network is built with fixed Kaiming-normal weights from seed 0: an *offline
substitute* (random-feature perceptual loss), named as such by :attr:`name`, which
the trainer writes to its log and ``run.json``. Its numbers are not comparable with
the paper's.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import torch
from torch import nn

from artgen.errors import DataError
from artgen.larm.checkpoint import read_torch_file

log = logging.getLogger(__name__)

# torchvision's vgg16 "D" and vgg19 "E" configurations; "M" = 2x2 max pooling
VGG16 = [64, 64, "M", 128, 128, "M", 256, 256, 256, "M", 512, 512, 512, "M",
         512, 512, 512, "M"]
VGG19 = [64, 64, "M", 128, 128, "M", 256, 256, 256, 256, "M",
         512, 512, 512, 512, "M", 512, 512, 512, 512, "M"]
OFFLINE = "random features, seed 0 (offline substitute: no ImageNet weights given)"


@dataclass(frozen=True)
class Network:
    """A perceptual loss's network and terms: the pooling, the indices in `features`
    whose outputs are compared and their weights, the weight of the pixels' own L1,
    and the input's normalisation ((x * scale - mean) / std); the sum is divided by
    `divisor`."""

    name: str
    pool: type
    taps: tuple[int, ...]
    weights: tuple[float, ...]
    pixel: float
    scale: float
    mean: tuple[float, float, float]
    std: tuple[float, float, float]
    divisor: float


NETWORKS = {
    "crn": Network("crn", nn.MaxPool2d, (3, 8, 13, 22, 31),
                   (1 / 2.6, 1 / 4.8, 1 / 3.7, 1 / 5.6, 10 / 1.5), 0.0, 1.0,
                   (0.485, 0.456, 0.406), (0.229, 0.224, 0.225), 1.0),
    "larm": Network("larm", nn.AvgPool2d, (4, 9, 18, 27, 35),
                    (1.0, 1 / 2.6, 1 / 4.8, 1 / 3.7, 10 / 1.5), 1.0, 255.0,
                    (123.68, 116.779, 103.939), (1.0, 1.0, 1.0), 255.0),
}
#: the `features` indices of the 16 convolutions, as MatConvNet's ``layers`` numbers them
CONVS = (0, 2, 5, 7, 10, 12, 14, 16, 19, 21, 23, 25, 28, 30, 32, 34)


def vgg_features(config: list = VGG19, depth: int = 32, pool: type = nn.MaxPool2d
                 ) -> nn.Sequential:
    """The first `depth` modules of torchvision's ``vgg19().features`` (or vgg16's),
    with `pool` for its 2x2 poolings."""
    layers, channels = [], 3
    for v in config:
        if v == "M":
            layers.append(pool(2, 2))
        else:
            layers += [nn.Conv2d(channels, v, 3, padding=1), nn.ReLU(inplace=True)]
            channels = v
    return nn.Sequential(*layers[:depth])


def load_features(features: nn.Sequential, path: str | Path, what: str) -> None:
    """Load torchvision VGG weights (a whole-model or a features state dict, keys
    ``features.N.*`` or ``N.*``) into `features`; a clear error for anything else."""
    path = Path(path)
    state = read_torch_file(path, f"{what} weights")
    if not isinstance(state, dict):
        raise DataError(f"{path}: not {what} weights (not a state dict)")
    state = state.get("state_dict", state)
    prefix = "features." if any(k.startswith("features.") for k in state) else ""
    mine = {k[len(prefix):]: v for k, v in state.items() if k.startswith(prefix)
            and k[len(prefix):].split(".")[0].isdigit()
            and int(k[len(prefix):].split(".")[0]) < len(features)}
    try:
        result = features.load_state_dict(mine, strict=False)
    except RuntimeError as exc:                 # shapes of another network
        raise DataError(f"{path}: not {what} weights ({str(exc).splitlines()[0]})") from None
    if result.missing_keys:
        raise DataError(f"{path}: not {what} weights (missing {result.missing_keys[:3]})")


def load_matconvnet(features: nn.Sequential, path: str | Path) -> None:
    """Load MatConvNet's ``imagenet-vgg-verydeep-19.mat`` (its ``layers``: each conv a
    struct whose ``weights`` are (H, W, in, out) and the bias) into `features`; a .mat
    file is data to scipy (v7.3 files, HDF5, are refused by name)."""
    import scipy.io
    path = Path(path)
    try:
        layers = scipy.io.loadmat(str(path))["layers"][0]
    except (ValueError, KeyError, NotImplementedError, OSError, TypeError) as exc:
        raise DataError(f"{path}: not MatConvNet VGG-19 weights "
                        f"({type(exc).__name__}: {str(exc).splitlines()[0][:200]})") from None
    for index in CONVS:
        if index >= len(features):
            break
        conv = features[index]
        try:
            weight, bias = layers[index][0][0]["weights"][0]
        except (IndexError, ValueError, KeyError) as exc:
            raise DataError(f"{path}: not MatConvNet VGG-19 weights (layer {index}: "
                            f"{type(exc).__name__})") from None
        weight = torch.from_numpy(weight.astype("float32")).permute(3, 2, 0, 1)
        if weight.shape != conv.weight.shape or bias.size != conv.out_channels:
            raise DataError(f"{path}: not MatConvNet VGG-19 weights (layer {index} has "
                            f"shape {tuple(weight.shape)}, not {tuple(conv.weight.shape)})")
        with torch.no_grad():
            conv.weight.copy_(weight)
            conv.bias.copy_(torch.from_numpy(bias.astype("float32").reshape(-1)))


class Perceptual(nn.Module):
    """loss(pred, target) for images (N, 3, H, W) in [0, 1] on network `net` (`NETWORKS`)
    with the weights of file `weights` (.mat: MatConvNet's; else torchvision's), or
    the offline substitute; frozen."""

    def __init__(self, weights: str | Path | None = None, net: str = "crn"):
        super().__init__()
        if net not in NETWORKS:
            raise DataError(f"perceptual network '{net}': expected one of "
                            f"{', '.join(NETWORKS)}")
        self.net = NETWORKS[net]
        self.features = vgg_features(VGG19, self.net.taps[-1] + 1, self.net.pool)
        what = "LARM's VGG-19 (average pooling)" if net == "larm" else "vgg19"
        if weights and str(weights).endswith(".mat"):
            load_matconvnet(self.features, weights)
            self.name = f"{what} with MatConvNet ImageNet weights from {weights}"
        elif weights:
            load_features(self.features, weights, "VGG-19")
            self.name = f"{what} with torchvision's ImageNet weights from {weights}" + (
                " (mapped onto it: LARM's are MatConvNet's, whose values differ)"
                if net == "larm" else "")
        else:
            g = torch.Generator().manual_seed(0)
            for m in self.features:
                if isinstance(m, nn.Conv2d):
                    fan_in = m.in_channels * 9
                    with torch.no_grad():
                        m.weight.copy_(torch.randn(m.weight.shape, generator=g)
                                       * (2.0 / fan_in) ** 0.5)
                        m.bias.zero_()
            self.name = f"{what} {OFFLINE}"
            log.warning("perceptual loss: %s", self.name)
        self.requires_grad_(False)
        self.eval()
        self.register_buffer("mean", torch.tensor(self.net.mean).view(1, 3, 1, 1),
                             persistent=False)
        self.register_buffer("std", torch.tensor(self.net.std).view(1, 3, 1, 1),
                             persistent=False)

    def train(self, mode: bool = True):
        return super().train(False)          # always frozen, always eval

    def normalised(self, x: torch.Tensor) -> torch.Tensor:
        return (x * self.net.scale - self.mean) / self.std

    def features_of(self, x: torch.Tensor) -> list[torch.Tensor]:
        """The outputs at the network's taps of normalised images (N, 3, H, W)."""
        out = []
        for i, layer in enumerate(self.features):
            x = layer(x)
            if i in self.net.taps:
                out.append(x)
        return out

    def forward(self, pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        # the target's features need no gradient: apart, its pass has no backward
        # (batched with pred, autograd would carry input gradients through all of it)
        pred, target = self.normalised(pred), self.normalised(target)
        with torch.no_grad():
            truth = self.features_of(target)
        loss = sum(w * (a - b).abs().mean()
                   for w, a, b in zip(self.net.weights, self.features_of(pred), truth))
        if self.net.pixel:
            loss = loss + self.net.pixel * (pred - target).abs().mean()
        return loss / self.net.divisor
