"""Mask thresholds fitted on training samples (`artgen larm calibrate`).

The foreground and part heads are trained with class-balanced BCE (positives and
negatives averaged apart), which inflates a small class's probability: a pixel that is
part with posterior r gets odds r/(1-r) times the view's negative-to-positive ratio,
so at 0.5 the part mask spreads over most of the object. The threshold that a model's
probabilities need is found where it is found for any classifier: on data it was
trained on, the value with the best mean IoU. It is stored in the checkpoint (with
where it came from) and every :class:`~artgen.larm.infer.Predictor` of that
checkpoint uses it; held-out scores stay held out.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from artgen.shards.folder import BuildFolder
from artgen.errors import DataError, UsageError
from artgen.scoring.heldout import sample_views
from artgen.larm import checkpoint
from artgen.metrics import iou

GRID = tuple(round(float(t), 2) for t in np.arange(0.05, 0.96, 0.05))
MASKS = ("fg", "part")


def mean_iou(probabilities: list[np.ndarray], truths: list[np.ndarray],
             grid=GRID) -> np.ndarray:
    """Per threshold of `grid`, the mean over views of the IoU (as `larm test` scores
    it) of probability > t with the true mask."""
    return np.mean([[iou(p > t, truth) for t in grid]
                    for p, truth in zip(probabilities, truths)], 0)


def fit_thresholds(predictor, build: str | Path, split: str = "train", samples: int = 8,
                   seed: int = 0) -> dict:
    """The fg and part thresholds of `predictor` with the best mean IoU over every
    non-input view of the first `samples` samples of `split`, with that IoU curve."""
    if not predictor.state["config"]["model"]["aux_heads"]:
        raise UsageError("the checkpoint has no foreground and part heads "
                         "(model.aux_heads = false): nothing to calibrate")
    keys = [e.key for e in BuildFolder(build).index(split)][:samples]
    if not keys:
        raise DataError(f"{build}: no samples in split '{split}' to calibrate on")
    size = predictor.state["config"]["data"]["size"]
    probs = {m: [] for m in MASKS}
    truth = {m: [] for m in MASKS}
    for key in keys:
        given, targets = sample_views(str(build), key, seed=seed, size=size)
        for t, item in zip(targets, predictor(given, [t.camera for t in targets],
                                              [t.q for t in targets])):
            for m in MASKS:
                probs[m].append(item[m])
                truth[m].append(getattr(t, m))
    fitted = {"build": str(build), "split": split, "samples": len(keys),
              "views": len(truth["fg"]), "grid": list(GRID), "iou": {}}
    for m in MASKS:
        curve = mean_iou(probs[m], truth[m])
        fitted[m] = float(GRID[int(np.argmax(curve))])
        fitted["iou"][m] = [round(float(v), 4) for v in curve]
    return fitted


def format_fit(fitted: dict) -> str:
    """The IoU curves of :func:`fit_thresholds` as text, the chosen values marked."""
    lines = [f"mean IoU on {fitted['views']} views of {fitted['samples']} samples of "
             f"{fitted['build']} (split {fitted['split']})",
             "threshold " + " ".join(f"{t:>5.2f}" for t in fitted["grid"])]
    for m in MASKS:
        lines.append(f"{m:<9s} " + " ".join(f"{v:>5.3f}" for v in fitted["iou"][m]))
    lines.append("chosen: " + ", ".join(
        f"{m} {fitted[m]:.2f} (IoU {max(fitted['iou'][m]):.3f}; at 0.50: "
        f"{fitted['iou'][m][GRID.index(0.5)]:.3f})" for m in MASKS))
    return "\n".join(lines)


def store_thresholds(path: str | Path, fitted: dict, out: str | Path | None = None) -> Path:
    """Write the checkpoint at `path` again (to `out`, default in place, atomically)
    with `fitted` as its mask thresholds."""
    state = checkpoint.load(path)
    state["thresholds"] = fitted
    target = Path(out or path)
    checkpoint.save(target, state)
    return target
