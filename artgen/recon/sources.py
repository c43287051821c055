"""View sources: what reconstruction queries for a camera and a joint state.

A source answers ``observe(cameras, qs)`` with one :class:`Observation` per pair: RGB,
planar depth, foreground and part masks. Two exist:

  * :class:`OracleSource`: artgen's own renders of the ground-truth variant (pyrender).
    With it the reconstruction code is tested on its own, free of model error.
  * :class:`ModelSource`: a LARM checkpoint's predictions from its posed input views.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, Sequence

import numpy as np

from artgen.cameras import Camera, orbit_camera
from artgen.render.plan import Plan, PlanConfig, View


@dataclass
class Observation:
    camera: Camera
    q: float
    rgb: np.ndarray          # (H, W, 3) uint8
    depth: np.ndarray        # (H, W) float32, 0 = no surface
    fg: np.ndarray           # (H, W) bool
    part: np.ndarray         # (H, W) bool


class ViewSource(Protocol):
    def observe(self, cameras: Sequence[Camera], qs: Sequence[float]) -> list[Observation]:
        ...


class OracleSource:
    """Ground-truth renders of a variant through a pyrender renderer."""

    def __init__(self, variant, renderer=None):
        from artgen.render.pyrender_backend import PyrenderRenderer
        self.variant = variant
        self.renderer = renderer or PyrenderRenderer()
        self.scene = self.renderer.scene(variant)

    def observe(self, cameras, qs) -> list[Observation]:
        plan = Plan([View(c, float(q), i) for i, (c, q) in enumerate(zip(cameras, qs))],
                    PlanConfig(views=len(cameras)))
        vs = self.renderer.render(self.variant, plan, self.scene)
        return [Observation(c, float(q), vs.rgb[i], vs.depth[i], vs.ids[i] > 0,
                            vs.part_of(vs.ids[i]) > 0)
                for i, (c, q) in enumerate(zip(cameras, qs))]


class ModelSource:
    """A LARM model's predictions (see artgen.larm.infer) from fixed inputs."""

    def __init__(self, predictor, inputs):
        self.predictor, self.inputs = predictor, inputs

    def observe(self, cameras, qs) -> list[Observation]:
        out = []
        for c, q, item in zip(cameras, qs, self.predictor(self.inputs, list(cameras), list(qs))):
            fg = item["fg_mask"]
            out.append(Observation(c, float(q), item["rgb"], item["depth"] * fg, fg,
                                   item["part_mask"] & fg))
        return out


def random_cameras(rng: np.random.Generator, count: int, size: int) -> list[Camera]:
    """Cameras around the front half of a normalized object (evaluation views)."""
    return [orbit_camera(rng.uniform(-90, 90), rng.uniform(0, 50), rng.uniform(1.3, 1.9),
                         rng.uniform(32, 42), size, size) for _ in range(count)]


def model_source(predictor, variant, renderer, seed: int = 0,
                 open_seed: int | None = None) -> tuple[ModelSource, int]:
    """A checkpoint's (`predictor`'s) view source for `variant` and its image size:
    3 ground-truth views at q=0 (cameras from `seed`: shared by the parts of a
    multi-part object) and 3 at q=1 (cameras from `open_seed`, default `seed`)."""
    import torch

    from artgen.larm.infer import Inputs
    size = predictor.state["config"]["data"]["size"]
    cams = (random_cameras(np.random.default_rng(seed), 3, size)
            + random_cameras(np.random.default_rng(seed if open_seed is None else open_seed),
                             3, size))
    qs = [0.0] * 3 + [1.0] * 3
    obs = OracleSource(variant, renderer).observe(cams, qs)
    rgb = torch.from_numpy(np.stack([o.rgb for o in obs])).permute(0, 3, 1, 2).contiguous()
    return ModelSource(predictor, Inputs(rgb, cams, qs, variant.key)), size
