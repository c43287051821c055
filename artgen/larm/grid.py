"""Sample grids: what a person looks at to see whether training works.

One column per view of the batch's first sample; truth above prediction for RGB and,
with aux heads, depth (shown where the foreground is) and the masks over the RGB
(part red, background dimmed).
"""
from __future__ import annotations

import numpy as np
import torch
from PIL import Image

from artgen.pictures import depth_image, mask_image


def _rgb(x: torch.Tensor) -> np.ndarray:
    return (x.detach().float().clamp(0, 1).permute(1, 2, 0).cpu().numpy() * 255 + 0.5).astype(np.uint8)


def _tiles(views: dict, i: int, predicted: bool) -> list[np.ndarray]:
    rgb = _rgb(views["rgb"][0, i])
    if "depth" not in views:
        return [rgb]
    fg = views["fg"][0, i, 0] > (0 if predicted else 0.5)
    part = views["part"][0, i, 0] > (0 if predicted else 0.5)
    depth = (views["depth"][0, i, 0].detach().float() * fg).cpu().numpy()
    return [rgb, depth_image(depth), mask_image(rgb, fg.cpu().numpy(), part.cpu().numpy())]


def sample_grid(pred: dict, truth: dict) -> Image.Image:
    """Grid image of prediction `pred` and `truth` (dicts of (B, V, C, H, W) tensors)."""
    columns = []
    for i in range(pred["rgb"].shape[1]):
        t, p = _tiles(truth, i, False), _tiles(pred, i, True)
        columns.append(np.concatenate([x for pair in zip(t, p) for x in pair]))
    return Image.fromarray(np.concatenate(columns, 1))
