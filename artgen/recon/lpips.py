"""LPIPS (Zhang et al. 2018, version 0.1, VGG-16 backbone), from weights a user gives.

Neither part of LPIPS can be downloaded here, so both are files: the backbone is
torchvision's VGG-16 (``vgg16-397923af.pth``, or any state dict with ``features.N.*``
keys), the linear layers are the ``lpips`` package's ``weights/v0.1/vgg.pth`` (keys
``linK.model.1.weight``). Without them LPIPS is not computed: there is no offline
substitute for a learned perceptual metric, and evaluation says so.

    d(x, y) = sum_l mean_hw( w_l . (f_l(x) / |f_l(x)| - f_l(y) / |f_l(y)|)^2 )

over the ReLU outputs of conv1_2, conv2_2, conv3_3, conv4_3 and conv5_3, with inputs
in [-1, 1] shifted and scaled as the reference implementation does.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from torch import nn

from artgen.errors import DataError
from artgen.larm.checkpoint import read_torch_file
from artgen.larm.perceptual import VGG16, load_features, vgg_features

LAYERS = (3, 8, 15, 22, 29)                   # ReLU indices in vgg16().features
CHANNELS = (64, 128, 256, 512, 512)
SHIFT = (-0.030, -0.088, -0.188)
SCALE = (0.458, 0.448, 0.450)


class LPIPS(nn.Module):
    def __init__(self, backbone: str | Path, linear: str | Path):
        super().__init__()
        self.features = vgg_features(VGG16, LAYERS[-1] + 1)
        load_features(self.features, backbone, "VGG-16")
        self.lins = nn.ModuleList(nn.Conv2d(c, 1, 1, bias=False) for c in CHANNELS)
        path = Path(linear)
        state = read_torch_file(path, "LPIPS linear-layer weights")
        try:
            for k, lin in enumerate(self.lins):
                lin.weight.data.copy_(state[f"lin{k}.model.1.weight"])
        except (KeyError, RuntimeError) as exc:
            raise DataError(f"{path}: not LPIPS v0.1 VGG linear layers ({exc})") from None
        self.name = f"LPIPS v0.1 vgg ({backbone}, {linear})"
        self.register_buffer("shift", torch.tensor(SHIFT).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("scale", torch.tensor(SCALE).view(1, 3, 1, 1), persistent=False)
        self.requires_grad_(False)
        self.eval()

    @torch.no_grad()
    def forward(self, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        """(N,) distances of images (N, 3, H, W) in [0, 1]."""
        h = (torch.cat([x, y]) * 2 - 1 - self.shift) / self.scale
        n, total, k = x.shape[0], torch.zeros(x.shape[0]), 0
        for i, layer in enumerate(self.features):
            h = layer(h)
            if i in LAYERS:
                f = h / (h.norm(dim=1, keepdim=True) + 1e-10)
                total = total + self.lins[k]((f[:n] - f[n:]) ** 2).mean((1, 2, 3))
                k += 1
        return total

    def images(self, a: list[np.ndarray], b: list[np.ndarray]) -> list[float]:
        """Distances of uint8 (H, W, 3) image pairs."""
        def stack(images):
            return torch.from_numpy(np.stack(images)).permute(0, 3, 1, 2).float() / 255
        return [float(d) for d in self(stack(a), stack(b))]
