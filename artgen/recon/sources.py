"""View sources: what reconstruction queries for a camera and a joint state.

A source answers ``observe(cameras, qs)`` with one :class:`Observation` per pair: RGB,
planar depth, foreground and part masks. Two exist:

  * :class:`OracleSource`: artgen's own renders of the ground-truth variant (pyrender).
    With it the reconstruction code is tested on its own, free of model error.
  * :class:`ModelSource`: a LARM checkpoint's predictions from its posed input views.
"""
from __future__ import annotations

from dataclasses import dataclass, field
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
    _surface: np.ndarray | None = field(default=None, init=False, repr=False, compare=False)

    def part_surface(self) -> np.ndarray:
        """The part's depth per pixel, flattened, NaN off the part, and one NaN past the
        end (where points outside the image look). Kept: render and compare asks for it
        at every step of its searches."""
        if self._surface is None:
            self._surface = np.append(np.where(self.part, self.depth, np.nan).ravel(), np.nan)
        return self._surface


class ViewSource(Protocol):
    def observe(self, cameras: Sequence[Camera], qs: Sequence[float]) -> list[Observation]:
        ...


class OracleSource:
    """Ground-truth renders of a variant through a pyrender renderer. Renders are
    deterministic, so the views last asked for (up to `keep_mb` of them) are kept and
    a view asked for again (the fusion cameras, which geometry scoring sees at the
    same states) is not redrawn."""

    def __init__(self, variant, renderer=None, keep_mb: float = 200):
        from artgen.render import get_renderer
        self.variant = variant
        self.renderer = renderer if renderer is not None else get_renderer("pyrender")
        self.scene = self.renderer.scene(variant)
        self.keep_mb, self._kept = keep_mb, {}   # (camera, q) -> Observation, oldest first

    def observe(self, cameras, qs) -> list[Observation]:
        keys = [(c.c2w.tobytes(), *c.fxfycxcy, c.width, c.height, float(q))
                for c, q in zip(cameras, qs)]
        new = [i for i, k in enumerate(keys) if k not in self._kept]
        if new:
            plan = Plan([View(cameras[i], float(qs[i]), j) for j, i in enumerate(new)],
                        PlanConfig(views=len(new)))
            vs = self.renderer.render(self.variant, plan, self.scene)
            for j, i in enumerate(new):
                o = Observation(cameras[i], float(qs[i]), vs.rgb[j], vs.depth[j],
                                vs.ids[j] > 0, vs.part_of(vs.ids[j]) > 0)
                for a in (o.rgb, o.depth, o.fg, o.part):   # shared by every asker
                    a.flags.writeable = False
                self._kept[keys[i]] = o
        out = [self._kept[k] for k in keys]
        for k in keys:                         # most recently asked for last
            self._kept[k] = self._kept.pop(k)
        size = sum(_nbytes(o) for o in self._kept.values()) / 2 ** 20
        while size > self.keep_mb:
            size -= _nbytes(self._kept.pop(next(iter(self._kept)))) / 2 ** 20
        return out


def _nbytes(o: Observation) -> int:
    return o.rgb.nbytes + o.depth.nbytes + o.fg.nbytes + o.part.nbytes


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
