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
import time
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


class OutOfTime(Exception):
    """The test's time budget ran out before the next prediction."""


class _Watched:
    """A predictor that predicts one target at a time, each counted on `bar`, and
    refuses to start one past `deadline` (a time.monotonic() value, or None)."""

    def __init__(self, predictor: Predictor, bar, deadline: float | None):
        self.predictor, self.bar, self.deadline = predictor, bar, deadline
        self.state = predictor.state

    def __call__(self, given, cameras, qs) -> list[dict]:
        out = []
        for camera, q in zip(cameras, qs):
            if self.deadline is not None and time.monotonic() > self.deadline:
                raise OutOfTime
            out += self.predictor(given, [camera], [q])
            self.bar.update(1)
        return out


def capped(targets: list, cap: int | None) -> list:
    """`cap` of a sample's targets spread evenly over its views (all when None)."""
    if cap is None or len(targets) <= cap:
        return targets
    return [targets[k] for k in np.linspace(0, len(targets) - 1, cap).round().astype(int)]


def score_models(models: dict[str, Predictor], build: str, split: str = "test",
                 samples: int | None = None, seed: int = 0, grid=GRID,
                 counterfactual_targets: int | None = None,
                 targets_per_sample: int | None = None, max_minutes: float | None = None,
                 progress: bool = False) -> dict:
    """Per group, the mean of every metric for each model (label -> predictor; none:
    only the baselines) and for each of :data:`~artgen.scoring.baselines.BASELINES`,
    and the number of targets; under "paired", per group, each model minus every source
    after it (the models listed later, then the baselines) as :func:`paired_difference`
    per metric; under "counterfactual", the models' counterfactual state test over the
    q values of `grid` (on `counterfactual_targets` intermediate targets per sample, or
    all). `targets_per_sample` caps each sample's targets (spread over its views);
    `max_minutes` stops the test before a prediction that would start later, with the
    samples scored whole so far (the one under way is left out); both are recorded
    under "caps" and "stopped". `progress`: a bar of predictions made and time left."""
    from tqdm import tqdm
    entries = BuildFolder(build).index(split)
    if not entries:
        raise DataError(f"{build}: no samples in split '{split}'")
    entries = entries[:samples] if samples else entries
    sizes = {p.state["config"]["data"]["size"] for p in models.values()}
    if len(sizes) > 1:
        raise DataError(f"the checkpoints were trained at different sizes {sorted(sizes)}")
    size = sizes.pop() if sizes else None
    deadline = None if max_minutes is None else time.monotonic() + 60 * max_minutes
    bar = tqdm(total=0, unit="prediction", desc="larm test", disable=not progress or
               not models, smoothing=0.3)
    watched = {label: _Watched(p, bar, deadline) for label, p in models.items()}
    rows = {g: {who: [] for who in [*models, *BASELINES]} for g in GROUPS}
    counterfactual = Counterfactual(watched, grid, per_sample=counterfactual_targets)
    objects: dict[str, list[str]] = {g: [] for g in GROUPS}   # each target's object
    scored, stopped = 0, None
    try:
        for n, entry in enumerate(entries):
            given, targets = sample_views(build, entry.key, seed=seed, size=size)
            targets = capped(targets, targets_per_sample)
            mid = sum(0.0 < t.q < 1.0 for t in targets)
            per_sample = len(models) * (len(targets) + len(grid) * min(
                mid, counterfactual_targets if counterfactual_targets else mid))
            bar.total = bar.n + per_sample * (len(entries) - n)     # samples are alike
            bar.refresh()
            try:
                kept = _score_sample(watched, given, targets, counterfactual)
            except OutOfTime:
                stopped = (f"the budget of {max_minutes:g} min ran out after {scored} of "
                           f"{len(entries)} samples")
                break
            for g, who, row in kept:
                rows[g][who].append(row)
            for t in targets:
                objects[group_of(t.q)].append(entry.object)
            scored += 1
    finally:
        bar.close()
    if not scored:
        raise DataError(f"{build}: no sample was scored within --max-minutes {max_minutes:g} "
                        "(one sample's predictions take longer: raise it, or cap "
                        "--targets and --grid)")
    out = {"build": str(build), "split": split, "samples": scored, "seed": seed,
           "caps": {"targets_per_sample": targets_per_sample, "grid": len(grid),
                    "counterfactual_targets": counterfactual_targets,
                    "max_minutes": max_minutes, "samples_planned": len(entries)},
           "stopped": stopped, "groups": {}, "paired": {}}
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


def _score_sample(models: dict, given, targets: list, counterfactual: Counterfactual
                  ) -> list[tuple[str, str, dict]]:
    """(group, source, scores) of every target of one sample for every model and
    baseline; the counterfactual test takes the sample only once all of it is made."""
    predicted = {label: predictor(given, [t.camera for t in targets],
                                  [t.q for t in targets])
                 for label, predictor in models.items()}
    kept = [(group_of(t.q), label, scores(item["rgb"], item["depth"], item["fg_mask"],
                                          item["part_mask"], t))
            for label, items in predicted.items() for t, item in zip(targets, items)]
    counterfactual.add(given, targets, predicted)
    baselines = Baselines(given)
    for t in targets:
        for name in BASELINES:
            item = baselines.predict(name, t)
            kept.append((group_of(t.q), name, scores(item["rgb"], item["depth"],
                                                     item["fg_mask"], item["part_mask"], t)))
    return kept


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
    caps = result.get("caps") or {}
    capped_by = [f"{caps['targets_per_sample']} targets each"] \
        if caps.get("targets_per_sample") else []
    capped_by += [result["stopped"]] if result.get("stopped") else []
    lines = [f"{result['build']} (split {result['split']}, {result['samples']} samples"
             + "".join(f"; {c}" for c in capped_by) + ")",
             f"{'group':<13s} {'targets':>7s} {'source':<{w}s} " +
             " ".join(f"{m:>9s}" for m in METRICS)]
    for g, values in result["groups"].items():
        for who, row in values.items():
            if who != "targets":
                lines.append(f"{g:<13s} {values['targets']:>7d} {who:<{w}s} " +
                             " ".join("        -" if row.get(m) is None else f"{row[m]:>9.4f}"
                                      for m in METRICS))
    return "\n".join(lines)
