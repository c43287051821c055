"""Baselines a model's held-out scores are read against, each scored like a model.

At 64 px much of a PSNR is the silhouette, so the table carries references for how
far simple answers get:

* `nearest input`: the input view whose camera is nearest to the target's, at the
  input state nearest to its q, with its depth off its own silhouette filled with its
  median foreground depth (a hole scored as depth 0 would be an artefact, not the
  baseline's error);
* `inputs' mean`: the mean of the input images, foreground and part where most
  inputs have them, depth the inputs' median foreground depth everywhere;
* `true silhouette`: the target's own foreground (an oracle) painted in the inputs'
  mean foreground colour on their mean background colour: an upper reference for any
  answer that gets the shape right and knows no colour; its part is the nearest input's.
"""
from __future__ import annotations

import numpy as np

NEAREST, MEAN, SILHOUETTE = "nearest input", "inputs' mean", "true silhouette"
BASELINES = (NEAREST, MEAN, SILHOUETTE)


def nearest_input(given, t) -> int:
    """The input view nearest to `t`'s camera among those at the input state nearest
    to its q."""
    state = 0.0 if t.q <= 0.5 else 1.0
    pool = [i for i, q in zip(given.sample["inputs"], given.q) if q == state]
    return min(pool, key=lambda i: np.linalg.norm(given.sample["cameras"][i].c2w[:3, 3]
                                                  - t.camera.c2w[:3, 3]))


def _view(given, i: int) -> tuple[np.ndarray, ...]:
    every = given.sample
    return (every["rgb"][i].permute(1, 2, 0).numpy(), every["depth"][i, 0].numpy(),
            every["fg"][i, 0].numpy().astype(bool), every["part"][i, 0].numpy().astype(bool))


def _median_depth(depth: np.ndarray, fg: np.ndarray) -> float:
    return float(np.median(depth[fg])) if fg.any() else 0.0


class Baselines:
    """The baselines' answers for the targets of one sample: its input views are read,
    averaged and measured once, not once per target."""

    def __init__(self, given):
        self.given = given
        views = [_view(given, i) for i in given.sample["inputs"]]
        rgb, depth, fg, part = (np.stack(a) for a in zip(*views))
        rgb = rgb.astype(np.float64)
        self.depth = _median_depth(depth, fg)            # the inputs' object depth
        self.mean = {"rgb": (rgb.mean(0) + 0.5).astype(np.uint8),
                     "fg_mask": fg.mean(0) > 0.5, "part_mask": part.mean(0) > 0.5}
        self.inside = rgb[fg].mean(0) if fg.any() else rgb.reshape(-1, 3).mean(0)
        self.outside = rgb[~fg].mean(0) if (~fg).any() else self.inside

    def predict(self, name: str, t) -> dict:
        """Baseline `name`'s answer for target `t`: rgb uint8, depth, fg_mask, part_mask."""
        flat = np.full(t.depth.shape, self.depth, np.float32)
        if name == NEAREST:
            rgb, depth, fg, part = _view(self.given, nearest_input(self.given, t))
            depth = np.where(fg, depth, _median_depth(depth, fg)).astype(np.float32)
            return {"rgb": rgb, "depth": depth, "fg_mask": fg, "part_mask": part}
        if name == MEAN:
            return {**self.mean, "depth": flat}
        if name == SILHOUETTE:
            image = np.where(t.fg[..., None], self.inside, self.outside)
            return {"rgb": (image + 0.5).astype(np.uint8), "depth": flat, "fg_mask": t.fg,
                    "part_mask": _view(self.given, nearest_input(self.given, t))[3]}
        raise KeyError(f"no baseline named {name!r}: expected one of {', '.join(BASELINES)}")
