"""Does a model render the joint state it is given? The counterfactual state test.

It needs no retraining and no ablation. At every intermediate target (0 < q < 1) the
model predicts the target's camera at the true q and at each q of a grid over [0, 1].
A model that renders the state does best at the true q:

* part IoU and the PSNR over the true part's pixels (`part_psnr`) drop at a wrong q
  (a grid q at least `wrong_by` from the truth);
* picking the grid q whose prediction is nearest the truth (RGB MSE over the image)
  recovers q better than chance. Chance is the mean |g - q| over the grid: a model
  blind to q ties at every grid q, and a tie scores the mean over the tied q.

A model trained without q shows no drop and chance error by construction, so the test
reads one checkpoint alone. Runs of several seeds are compared by the scripts that pool
these figures with the seed as the unit (`benchmarks/larm_evidence.py`).
"""
from __future__ import annotations

import math

import numpy as np

from artgen.metrics import iou, psnr

GRID = tuple(float(q) for q in np.round(np.linspace(0.0, 1.0, 11), 6))
WRONG_BY = 0.25
FIGURES = ("part_iou_true", "part_iou_wrong", "part_iou_drop", "part_psnr_true",
           "part_psnr_wrong", "part_psnr_drop", "q_error", "q_chance", "q_gain")


def recovered_error(mse: np.ndarray, grid: np.ndarray, q: float) -> float:
    """|q_hat - q| for the grid q of least `mse`; over a tie, the mean over the tied q."""
    best = mse <= mse.min() * (1 + 1e-9) + 1e-15
    return float(np.abs(grid[best] - q).mean())


class Counterfactual:
    """Accumulates the test over samples (:meth:`add`) for each model; :meth:`result`
    gives per model the mean of each of :data:`FIGURES` and the number of targets."""

    def __init__(self, models: dict, grid=GRID, wrong_by: float = WRONG_BY,
                 per_sample: int | None = None):
        self.models, self.wrong_by, self.per_sample = models, wrong_by, per_sample
        self.grid = np.asarray(grid, dtype=np.float64)
        self.rows: dict[str, list[dict]] = {label: [] for label in models}

    def add(self, given, targets: list, at_truth: dict[str, list[dict]]) -> None:
        """Score the intermediate ones of `targets` (evaluation Targets of one sample,
        whose inputs are `given`; `at_truth`: each model's predictions of them at their
        own q, as the held-out table made them): all, or `per_sample` of them spread
        evenly over the sample's views (each costs a prediction per grid q)."""
        mid = [n for n, t in enumerate(targets) if 0.0 < t.q < 1.0]
        if not mid:
            return
        if self.per_sample is not None and len(mid) > self.per_sample:
            mid = [mid[k] for k in np.linspace(0, len(mid) - 1, self.per_sample).round()
                   .astype(int)]
        k = len(self.grid)
        cameras = [targets[n].camera for n in mid for _ in range(k)]
        qs = [float(q) for _ in mid for q in self.grid]
        made = {}                # every model's rows first: a sample counts whole or not
        for label, predictor in self.models.items():
            items = predictor(given, cameras, qs)
            made[label] = [self._row(targets[n], at_truth[label][n], items[j * k:(j + 1) * k])
                           for j, n in enumerate(mid)]
        for label, rows in made.items():
            self.rows[label] += rows

    def _row(self, t, true: dict, at_grid: list[dict]) -> dict:
        wrong = np.abs(self.grid - t.q) >= self.wrong_by
        truth = t.rgb.astype(np.float64) / 255
        mse = np.array([((p["rgb"] / 255 - truth) ** 2).mean() for p in at_grid])
        row = {"q_error": recovered_error(mse, self.grid, t.q),
               "q_chance": float(np.abs(self.grid - t.q).mean())}
        row["q_gain"] = row["q_chance"] - row["q_error"]
        part_iou = [iou(p["part_mask"], t.part) for p in at_grid]
        row["part_iou_true"] = iou(true["part_mask"], t.part)
        row["part_iou_wrong"] = float(np.mean(np.array(part_iou)[wrong]))
        if t.part.any():
            row["part_psnr_true"] = psnr(true["rgb"][t.part], t.rgb[t.part])
            row["part_psnr_wrong"] = float(np.mean([psnr(p["rgb"][t.part], t.rgb[t.part])
                                                    for p, w in zip(at_grid, wrong) if w]))
        else:
            row["part_psnr_true"] = row["part_psnr_wrong"] = math.nan
        row["part_iou_drop"] = row["part_iou_true"] - row["part_iou_wrong"]
        row["part_psnr_drop"] = row["part_psnr_true"] - row["part_psnr_wrong"]
        return row

    def result(self) -> dict:
        out = {"grid": self.grid.tolist(), "wrong_by": self.wrong_by}
        for label, rows in self.rows.items():
            figures = {}
            for f in FIGURES:
                kept = [r[f] for r in rows if not math.isnan(r[f])]
                figures[f] = float(np.mean(kept)) if kept else None
            out[label] = {"targets": len(rows), **figures}
        return out


def format_counterfactual(result: dict) -> str:
    """:class:`Counterfactual` results as text lines."""
    labels = [k for k, v in result.items() if isinstance(v, dict)]
    w = max([16, *map(len, labels)])
    shown = ("part_iou_true", "part_iou_wrong", "part_psnr_true", "part_psnr_wrong",
             "q_error", "q_chance")
    lines = [f"counterfactual state: each intermediate target at its q and at "
             f"{len(result['grid'])} grid q (wrong: {result['wrong_by']:g} or more away)",
             f"{'source':<{w}s} {'targets':>7s} " + " ".join(f"{f:>15s}" for f in shown)]
    for label in labels:
        row = result[label]
        lines.append(f"{label:<{w}s} {row['targets']:>7d} " + " ".join(
            f"{'-':>15s}" if row[f] is None else f"{row[f]:>15.4f}" for f in shown))
    return "\n".join(lines)
