"""Held-out evaluation of a checkpoint (`artgen larm test`): novel views at novel joint
states of samples the model never saw, against the simplest baseline there is.

For every sample of a build's split: the inputs are the loader's (3 views at q=0 and
3 at q=1, drawn from `seed`), the targets every other view. Each target is predicted
and scored (PSNR and SSIM of RGB, mean absolute error of the depth head inside the true
foreground, foreground IoU and part IoU of the predictor's masks), in two groups:
targets at an input state (q = 0 or 1: a novel view) and at an intermediate one
(0 < q < 1: a novel view and state). The baseline answers every target with the input
view whose camera is nearest to the target's, at the input state nearest to the
target's q, as it is.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from artgen.shards.folder import BuildFolder
from artgen.cameras import Camera
from artgen.errors import DataError
from artgen.scoring.baselines import BASELINES, Baselines
from artgen.scoring.counterfactual import GRID, Counterfactual
from artgen.larm.infer import Inputs, Predictor, inputs_from_build
from artgen.metrics import iou, psnr, ssim

GROUPS = ("input_state", "intermediate")
METRICS = ("psnr", "part_psnr", "fg_psnr", "ssim", "fg_ssim", "depth_err", "fg_iou",
           "part_iou")


@dataclass
class Target:
    """What one target view is scored against, and where it came from."""
    key: str
    view: int
    q: float
    camera: Camera
    rgb: np.ndarray          # (H, W, 3) uint8
    depth: np.ndarray        # (H, W) float32
    fg: np.ndarray           # (H, W) bool
    part: np.ndarray         # (H, W) bool


def group_of(q: float) -> str:
    return "input_state" if q in (0.0, 1.0) else "intermediate"


def scores(rgb: np.ndarray, depth: np.ndarray, fg: np.ndarray, part: np.ndarray,
           t: Target) -> dict[str, float]:
    """The metrics of one prediction (rgb uint8, depth, fg and part bool) of `t`.
    `part_psnr` is the RGB PSNR on the true part's pixels alone (NaN where the part is
    hidden): where the joint state shows, which whole-image PSNR all but averages away;
    `fg_psnr` and `fg_ssim` the same inside the true foreground (at small sizes much of
    a whole-image score is the background)."""
    return {"psnr": psnr(rgb, t.rgb),
            "part_psnr": psnr(rgb[t.part], t.rgb[t.part]) if t.part.any() else math.nan,
            "fg_psnr": psnr(rgb[t.fg], t.rgb[t.fg]) if t.fg.any() else math.nan,
            "ssim": ssim(rgb, t.rgb), "fg_ssim": ssim(rgb, t.rgb, mask=t.fg),
            "depth_err": float(np.abs(depth - t.depth)[t.fg].mean()) if t.fg.any() else 0.0,
            "fg_iou": iou(fg, t.fg), "part_iou": iou(part, t.part)}


def sample_views(build: str, key: str, inputs: int = 3, seed: int = 0,
                 size: int | None = None) -> tuple[Inputs, list[Target]]:
    """(the loader's inputs, every other view as a target) of one sample."""
    given = inputs_from_build(build, key, inputs, size, seed)
    every = given.sample
    targets = [Target(key, i, float(every["q"][i]), cam,
                      every["rgb"][i].permute(1, 2, 0).numpy(), every["depth"][i, 0].numpy(),
                      every["fg"][i, 0].numpy(), every["part"][i, 0].numpy())
               for i, cam in enumerate(every["cameras"]) if i not in every["inputs"]]
    return given, targets


def score_models(models: dict[str, Predictor], build: str, split: str = "test",
             samples: int | None = None, seed: int = 0, grid=GRID,
             counterfactual_targets: int | None = None) -> dict:
    """Per group, the mean of every metric for each model (label -> predictor; none:
    only the baselines) and for each of :data:`~artgen.scoring.baselines.BASELINES`,
    and the number of targets; under "paired", per group, each model minus every source
    after it (the models listed later, then the baselines) as :func:`paired_difference`
    per metric; under "counterfactual", the models' counterfactual state test over the
    q values of `grid` (on `counterfactual_targets` intermediate targets per sample, or
    all)."""
    entries = BuildFolder(build).index(split)
    if not entries:
        raise DataError(f"{build}: no samples in split '{split}'")
    entries = entries[:samples] if samples else entries
    sizes = {p.state["config"]["data"]["size"] for p in models.values()}
    if len(sizes) > 1:
        raise DataError(f"the checkpoints were trained at different sizes {sorted(sizes)}")
    size = sizes.pop() if sizes else None
    rows = {g: {who: [] for who in [*models, *BASELINES]} for g in GROUPS}
    counterfactual = Counterfactual(models, grid, per_sample=counterfactual_targets)
    objects: dict[str, list[str]] = {g: [] for g in GROUPS}   # each target's object
    for entry in entries:
        given, targets = sample_views(build, entry.key, seed=seed, size=size)
        for t in targets:
            objects[group_of(t.q)].append(entry.object)
        predicted = {label: predictor(given, [t.camera for t in targets],
                                      [t.q for t in targets])
                     for label, predictor in models.items()}
        for label, items in predicted.items():
            for t, item in zip(targets, items):
                rows[group_of(t.q)][label].append(scores(
                    item["rgb"], item["depth"], item["fg_mask"], item["part_mask"], t))
        counterfactual.add(given, targets, predicted)
        baselines = Baselines(given)
        for t in targets:
            for name in BASELINES:
                item = baselines.predict(name, t)
                rows[group_of(t.q)][name].append(scores(
                    item["rgb"], item["depth"], item["fg_mask"], item["part_mask"], t))
    out = {"build": str(build), "split": split, "samples": len(entries), "seed": seed,
           "groups": {}, "paired": {}}
    if models:
        out["counterfactual"] = counterfactual.result()
    for g, by in rows.items():
        if by[BASELINES[0]]:
            out["groups"][g] = {"targets": len(by[BASELINES[0]]), **{
                who: {m: _mean([r[m] for r in got]) for m in METRICS}
                for who, got in by.items()}}
            sources = list(by)
            out["paired"][g] = {
                f"{a} - {b}": {m: paired_difference([r[m] for r in by[a]],
                                                    [r[m] for r in by[b]], objects[g])
                               for m in METRICS}
                for i, a in enumerate(sources) for b in sources[i + 1:] if a in models}
    return out


def paired_difference(a: list[float], b: list[float], objects: list[str]) -> dict | None:
    """The mean over targets of a - b (the difference of the table's two means), with
    its standard error clustered by object: the targets of one object share its shape
    and are not independent, the objects are. `objects`: each target's object; targets
    where either is NaN are left out; None when none is left."""
    d = np.array(a, dtype=float) - np.array(b, dtype=float)
    kept = ~np.isnan(d)
    if not kept.any():
        return None
    d, groups = d[kept], np.array(objects)[kept]
    residual = d - d.mean()
    per_object = np.array([residual[groups == o].sum() for o in np.unique(groups)])
    n = len(per_object)
    se = math.sqrt(n / (n - 1) * (per_object ** 2).sum()) / len(d) if n > 1 else math.nan
    return {"diff": float(d.mean()), "se": se, "objects": n}


def _plus_minus(cell: dict) -> str:
    return f"{cell['diff']:+.3f}±{cell['se']:.3f}"


def format_paired(result: dict) -> str:
    """The paired differences of :func:`score_models` as text: model minus each later
    source, per group and metric, as diff±se (se clustered by object)."""
    pairs = [(g, pair, row) for g, by in result.get("paired", {}).items()
             for pair, row in by.items()]
    if not pairs:
        return ""
    w = max(label_width(pair for _, pair, _ in pairs), 20)
    objects = max(c["objects"] for _, _, row in pairs for c in row.values() if c)
    lines = [f"paired differences, mean over targets ± standard error over "
             f"{objects} objects",
             f"{'group':<13s} {'difference':<{w}s} " + " ".join(f"{m:>15s}" for m in METRICS)]
    for g, pair, row in pairs:
        lines.append(f"{g:<13s} {pair:<{w}s} " + " ".join(
            f"{'-' if row[m] is None else _plus_minus(row[m]):>15s}" for m in METRICS))
    return "\n".join(lines)


def _mean(values: list[float]) -> float | None:
    """The mean of the values that are not NaN (None, JSON's null, when none is)."""
    kept = [v for v in values if not math.isnan(v)]
    return float(np.mean(kept)) if kept else None


def label_width(names) -> int:
    """The source column's width: 16, or the longest name (names are never cut)."""
    return max([16, *map(len, names)])


def format_table(result: dict) -> str:
    """The result of :func:`score_models` as a text table, a line per group and source."""
    w = label_width(who for values in result["groups"].values() for who in values
               if who != "targets")
    lines = [f"{result['build']} (split {result['split']}, {result['samples']} samples)",
             f"{'group':<13s} {'targets':>7s} {'source':<{w}s} " +
             " ".join(f"{m:>9s}" for m in METRICS)]
    for g, values in result["groups"].items():
        for who, row in values.items():
            if who != "targets":
                lines.append(f"{g:<13s} {values['targets']:>7d} {who:<{w}s} " +
                             " ".join("        -" if row.get(m) is None else f"{row[m]:>9.4f}"
                                      for m in METRICS))
    return "\n".join(lines)
