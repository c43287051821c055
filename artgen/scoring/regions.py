"""Where a model's RGB error is on a paired sample: the pixels the part sweeps, the
rest of the object, the background, at the input states and between them."""
from __future__ import annotations

import numpy as np

from artgen.errors import DataError
from artgen.larm.infer import Predictor
from artgen.metrics import psnr_from_mse
from artgen.scoring.heldout import GROUPS, group_of, label_width
from artgen.scoring.paired import STRIP_STATES, Paired


REGIONS = ("swept", "still_fg", "background")


def region_masks(rgb: np.ndarray, fg: np.ndarray, moved_at: float = 0.1) -> tuple:
    """The :data:`REGIONS` of the pixels of cameras seen at several states: rgb
    (..., S, H, W, 3) and fg (..., S, H, W), the S states on the axis before the image.
    `swept`: some channel changes by more than `moved_at` between two states;
    `still_fg`: the rest of the foreground at any state; `background`: the rest."""
    swept = (rgb.max(-4) - rgb.min(-4)).max(-1) > moved_at
    seen_fg = fg.any(-3)
    return swept, seen_fg & ~swept, ~seen_fg & ~swept


class RegionPSNR:
    """Where is each model's RGB error? At every camera of a paired sample seen at all
    of `states` that is no input's, the pixels split into `swept` (the truth changes by
    more than `moved_at` in some channel between two of the states: where the part is
    or passes), `still_fg` (the rest of the foreground at any state) and `background`.
    Per model and state group (input states q = 0 and 1, intermediate ones): the PSNR of
    its predictions over each region's pixels, pooled (None for an empty region).
    Whether a loss on the still pixels is the same at the input states tells q leaking
    into the picture (it would grow between them) from a model that draws the still
    object worse whatever q is. `share`: each region's share of the pixels."""
    name = "regions"

    def __init__(self, models: dict[str, Predictor], states=STRIP_STATES,
                 moved_at: float = 0.1):
        self.models, self.states, self.moved_at = models, states, moved_at
        self.groups = [g for g in GROUPS if any(group_of(q) == g for q in states)]
        self.errors = {label: np.zeros((len(self.groups), len(REGIONS))) for label in models}
        self.counts = np.zeros((len(self.groups), len(REGIONS)))
        self.cameras = 0

    def add(self, sample: Paired) -> None:
        seen = sample.cameras(self.states)
        if not seen:
            return
        views = np.array([[s[round(q, 6)] for q in self.states] for s in seen])  # (N, S)
        rgb = sample.rgb[views]                                       # (N, S, H, W, 3)
        masks = region_masks(rgb, sample.fg[views], self.moved_at)    # each (N, H, W)
        self.cameras += len(seen)
        for g, group in enumerate(self.groups):
            at = [i for i, q in enumerate(self.states) if group_of(q) == group]
            self.counts[g] += [m.sum() * len(at) for m in masks]
            truths = rgb[:, at]                                       # (N, A, H, W, 3)
            cams = np.repeat(views[:, 0], len(at)).tolist()
            qs = [self.states[i] for i in at] * len(seen)
            for label, predictor in self.models.items():
                pred = sample.predict(predictor, cams, qs).reshape(truths.shape)
                error = ((pred - truths) ** 2).mean(-1).sum(1)        # (N, H, W)
                self.errors[label][g] += [error[m].sum() for m in masks]

    def result(self, build: str, size: int) -> dict:
        if not self.cameras:
            raise DataError(f"{build}: no camera seen at every q of {list(self.states)} "
                            "apart from the inputs' (region PSNR needs a paired build)")
        total = self.counts.sum(0)
        out = {"cameras": self.cameras, "states": list(self.states),
               "share": dict(zip(REGIONS, (total / total.sum()).tolist()))}
        for label, sums in self.errors.items():
            out[label] = {group: {r: float(psnr_from_mse(e / n)) if n else None
                                  for r, e, n in zip(REGIONS, row, counts)}
                          for group, row, counts in zip(self.groups, sums, self.counts)}
        return out


def format_regions(result: dict) -> str:
    """:class:`RegionPSNR` results as text lines."""
    rows = [(label, group, row) for label, groups in result.items()
            if isinstance(groups, dict) and label != "share"
            for group, row in groups.items()]
    w = label_width(label for label, _, _ in rows)
    share = ", ".join(f"{r} {result['share'][r]:.1%}" for r in REGIONS)
    lines = [f"RGB PSNR by region at q = {', '.join(f'{q:g}' for q in result['states'])}, "
             f"{result['cameras']} cameras ({share} of the pixels)",
             f"{'group':<12s} {'source':<{w}s} " + " ".join(f"{r:>10s}" for r in REGIONS)]
    for label, group, row in sorted(rows, key=lambda r: GROUPS.index(r[1])):
        lines.append(f"{group:<12s} {label:<{w}s} " + " ".join(
            f"{'-':>10s}" if row[r] is None else f"{row[r]:>10.4f}" for r in REGIONS))
    return "\n".join(lines)
