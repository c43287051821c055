"""Perceptual loss on VGG-19 features (the LVSM/LARM RGB term's second half).

The network is torchvision's VGG-19 ``features`` stack, built here layer for layer so
that torchvision's weights file (``vgg19-dcbb9e9d.pth``, or any state dict with
``features.N.*`` or ``N.*`` keys) loads without torchvision. The loss is the weighted L1
distance of the ReLU outputs of conv1_2, conv2_2, conv3_2, conv4_2 and conv5_2 (the
layers and weights of Chen & Koltun's cascaded refinement networks, as LVSM uses).

ImageNet weights cannot be downloaded on every machine. Without a weights file the
same network is built with fixed Kaiming-normal weights from seed 0: an *offline
substitute* (random-feature perceptual loss), named as such by :attr:`name`, which
the trainer writes to its log and metrics. Its numbers are not comparable with the
paper's.
"""
from __future__ import annotations

import logging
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
# index in `features` of the ReLU after conv1_2, conv2_2, conv3_2, conv4_2, conv5_2
LAYERS = (3, 8, 13, 22, 31)
WEIGHTS = (1 / 2.6, 1 / 4.8, 1 / 3.7, 1 / 5.6, 10 / 1.5)
MEAN = (0.485, 0.456, 0.406)
STD = (0.229, 0.224, 0.225)
OFFLINE = "vgg19 random features, seed 0 (offline substitute: no ImageNet weights given)"


def vgg_features(config: list = VGG19, depth: int = LAYERS[-1] + 1) -> nn.Sequential:
    """The first `depth` modules of torchvision's ``vgg19().features`` (or vgg16's)."""
    layers, channels = [], 3
    for v in config:
        if v == "M":
            layers.append(nn.MaxPool2d(2, 2))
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


class Perceptual(nn.Module):
    """loss(pred, target) for images (N, 3, H, W) in [0, 1]; frozen network."""

    def __init__(self, weights: str | Path | None = None):
        super().__init__()
        self.features = vgg_features()
        if weights:
            load_features(self.features, weights, "VGG-19")
            self.name = f"vgg19 ImageNet features from {weights}"
        else:
            g = torch.Generator().manual_seed(0)
            for m in self.features:
                if isinstance(m, nn.Conv2d):
                    fan_in = m.in_channels * 9
                    with torch.no_grad():
                        m.weight.copy_(torch.randn(m.weight.shape, generator=g)
                                       * (2.0 / fan_in) ** 0.5)
                        m.bias.zero_()
            self.name = OFFLINE
            log.warning("perceptual loss: %s", OFFLINE)
        self.requires_grad_(False)
        self.eval()
        self.register_buffer("mean", torch.tensor(MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(STD).view(1, 3, 1, 1), persistent=False)

    def train(self, mode: bool = True):
        return super().train(False)          # always frozen, always eval

    def features_of(self, x: torch.Tensor) -> list[torch.Tensor]:
        """The ReLU outputs at LAYERS of images (N, 3, H, W) in [0, 1]."""
        x, out = (x - self.mean) / self.std, []
        for i, layer in enumerate(self.features):
            x = layer(x)
            if i in LAYERS:
                out.append(x)
        return out

    def forward(self, pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        # the target's features need no gradient: apart, its pass has no backward
        # (batched with pred, autograd would carry input gradients through all of it)
        with torch.no_grad():
            truth = self.features_of(target)
        return sum(w * (a - b).abs().mean()
                   for w, a, b in zip(WEIGHTS, self.features_of(pred), truth))
