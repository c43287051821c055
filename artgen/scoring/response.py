"""The state response: does a model's prediction change with q where the object does
(`artgen larm test` on a paired build)."""
from __future__ import annotations

import numpy as np

from artgen.errors import DataError
from artgen.larm.infer import Predictor
from artgen.scoring.heldout import label_width
from artgen.scoring.paired import Paired


class StateResponse:
    """Does a model's prediction change with q where the object does? At every camera
    of a paired sample seen at both `states` that is no input's, the truth's change from
    the first state to the last marks the moved pixels (an RGB channel changes by more
    than `moved_at`). Per model: `response`, its mean |change| over the moved pixels as
    a share of the truth's (0: the same at every q; 1: as much as the truth);
    `agreement`, the cosine of its change and the truth's there (1: the same way);
    `still`, its mean |change| elsewhere in the foreground (0 is right)."""
    name = "state_response"

    def __init__(self, models: dict[str, Predictor], states=(0.0, 1.0),
                 moved_at: float = 0.1):
        self.models, self.moved_at = models, moved_at
        self.first, self.last = round(states[0], 6), round(states[-1], 6)
        self.sums = {label: np.zeros(4) for label in models}  # |d|, d.true, |d|^2, still
        self.truth_abs = self.truth_sq = 0.0
        self.moved_px = self.still_px = self.cameras = 0

    def add(self, sample: Paired) -> None:
        first, last = self.first, self.last
        pairs = sample.cameras((first, last))
        if not pairs:
            return
        a, b = [v[first] for v in pairs], [v[last] for v in pairs]
        true = sample.rgb[b] - sample.rgb[a]                           # (N, H, W, 3)
        moved = np.abs(true).max(-1) > self.moved_at
        still = ~moved & (sample.fg[a] | sample.fg[b])
        self.truth_abs += np.abs(true)[moved].sum()
        self.truth_sq += (true[moved] ** 2).sum()
        self.moved_px += moved.sum()
        self.still_px += still.sum()
        self.cameras += len(pairs)
        for label, predictor in self.models.items():
            d = (sample.predict(predictor, a, [last] * len(a))
                 - sample.predict(predictor, a, [first] * len(a)))
            self.sums[label] += [np.abs(d)[moved].sum(), (d * true)[moved].sum(),
                                 (d[moved] ** 2).sum(), np.abs(d)[still].sum()]

    def result(self, build: str, size: int) -> dict:
        if not self.cameras:
            raise DataError(f"{build}: no camera seen at q = {self.first:g} and "
                            f"{self.last:g} apart from the inputs' (state response needs "
                            "a paired build)")
        out = {"cameras": self.cameras,
               "moved_share": float(self.moved_px / self.cameras / (size * size))}
        for label, (d_abs, dot, d_sq, d_still) in self.sums.items():
            out[label] = {
                "response": float(d_abs / max(self.truth_abs, 1e-9)),
                "agreement": float(dot / max(np.sqrt(d_sq * self.truth_sq), 1e-9)),
                "still": float(d_still / max(self.still_px, 1) / 3)}
        return out


def format_response(result: dict) -> str:
    """:class:`StateResponse` results as text lines."""
    w = label_width(k for k, row in result.items() if isinstance(row, dict))
    lines = [f"state response, q = 0 -> 1 at {result['cameras']} cameras (moved pixels: "
             f"{result['moved_share']:.1%} of the image)",
             f"{'source':<{w}s} {'response':>9s} {'agreement':>9s} {'still':>9s}"]
    for label, row in result.items():
        if isinstance(row, dict):
            lines.append(f"{label:<{w}s} {row['response']:>9.4f} {row['agreement']:>9.4f}"
                         f" {row['still']:>9.4f}")
    return "\n".join(lines)
