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
from artgen.metrics import iou, psnr, psnr_from_mse, ssim

GROUPS = ("input_state", "intermediate")
METRICS = ("psnr", "part_psnr", "fg_psnr", "ssim", "fg_ssim", "depth_err", "fg_iou",
           "part_iou")
STRIP_STATES = (0.0, 0.25, 0.5, 0.75, 1.0)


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


def evaluate(models: dict[str, Predictor], build: str, split: str = "test",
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
    """The paired differences of :func:`evaluate` as text: model minus each later
    source, per group and metric, as diff±se (se clustered by object)."""
    pairs = [(g, pair, row) for g, by in result.get("paired", {}).items()
             for pair, row in by.items()]
    if not pairs:
        return ""
    w = max(_width(pair for _, pair, _ in pairs), 20)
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


def _width(names) -> int:
    """The source column's width: 16, or the longest name (names are never cut)."""
    return max([16, *map(len, names)])


def format_table(result: dict) -> str:
    """The result of :func:`evaluate` as a text table, a line per group and source."""
    w = _width(who for values in result["groups"].values() for who in values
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


def _cameras_at(views: list[dict], states) -> dict[int, dict[float, int]]:
    """camera_index -> {q: view} of the cameras seen at every one of `states`."""
    by_camera: dict[int, dict[float, int]] = {}
    for i, v in enumerate(views):
        by_camera.setdefault(v["camera_index"], {})[round(v["q"], 6)] = i
    return {c: seen for c, seen in by_camera.items()
            if all(round(q, 6) in seen for q in states)}


def paired_keys(build: str, split: str, states=STRIP_STATES, limit: int | None = None
                ) -> list[str]:
    """Samples of `split` with a camera seen at every one of `states` (paired plans)."""
    folder, found = BuildFolder(build), []
    for entry in folder.index(split):
        if limit is not None and len(found) == limit:
            break
        if _cameras_at(folder.sample(entry.key)[0]["views"], states):
            found.append(entry.key)
    return found


@dataclass
class Paired:
    """One paired sample as the measures below read it: the loader's inputs, every
    view's RGB as floats in [0, 1] and its true foreground."""
    given: Inputs
    rgb: np.ndarray          # (V, H, W, 3) float32
    fg: np.ndarray           # (V, H, W) bool

    @classmethod
    def load(cls, build: str, key: str, size: int, seed: int = 0) -> "Paired":
        given = inputs_from_build(build, key, size=size, seed=seed)
        return cls(given, given.sample["rgb"].float().permute(0, 2, 3, 1).numpy() / 255,
                   given.sample["fg"][:, 0].numpy().astype(bool))

    def cameras(self, states) -> list[dict[float, int]]:
        """{q: view} of each camera seen at every one of `states`, none of them an
        input view."""
        inputs = set(self.given.sample["inputs"])
        return [seen for seen in _cameras_at(self.given.sample["meta"]["views"],
                                             states).values()
                if not {seen[round(q, 6)] for q in states} & inputs]

    def predict(self, predictor: Predictor, views: list[int], qs: list[float]
                ) -> np.ndarray:
        """The predictor's RGB at each of `views`' cameras at the matching q of `qs`,
        (N, H, W, 3) float."""
        cameras = [self.given.sample["cameras"][v] for v in views]
        return np.stack([p["rgb"] for p in predictor(self.given, cameras, list(qs))]
                        ).astype(np.float32) / 255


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


def paired_scores(models: dict[str, Predictor], build: str, keys: list[str],
                  seed: int = 0, measures=(StateResponse, RegionPSNR)) -> dict:
    """Each of `measures` ({name: result}) over the paired samples `keys` of `build`,
    every sample loaded once for all of them."""
    size = next(iter(models.values())).state["config"]["data"]["size"]
    running = [measure(models) for measure in measures]
    for key in keys:
        sample = Paired.load(build, key, size, seed)
        for measure in running:
            measure.add(sample)
    return {measure.name: measure.result(build, size) for measure in running}


def format_regions(result: dict) -> str:
    """:class:`RegionPSNR` results as text lines."""
    rows = [(label, group, row) for label, groups in result.items()
            if isinstance(groups, dict) and label != "share"
            for group, row in groups.items()]
    w = _width(label for label, _, _ in rows)
    share = ", ".join(f"{r} {result['share'][r]:.1%}" for r in REGIONS)
    lines = [f"RGB PSNR by region at q = {', '.join(f'{q:g}' for q in result['states'])}, "
             f"{result['cameras']} cameras ({share} of the pixels)",
             f"{'group':<12s} {'source':<{w}s} " + " ".join(f"{r:>10s}" for r in REGIONS)]
    for label, group, row in sorted(rows, key=lambda r: GROUPS.index(r[1])):
        lines.append(f"{group:<12s} {label:<{w}s} " + " ".join(
            f"{'-':>10s}" if row[r] is None else f"{row[r]:>10.4f}" for r in REGIONS))
    return "\n".join(lines)


def format_response(result: dict) -> str:
    """:class:`StateResponse` results as text lines."""
    w = _width(k for k, row in result.items() if isinstance(row, dict))
    lines = [f"state response, q = 0 -> 1 at {result['cameras']} cameras (moved pixels: "
             f"{result['moved_share']:.1%} of the image)",
             f"{'source':<{w}s} {'response':>9s} {'agreement':>9s} {'still':>9s}"]
    for label, row in result.items():
        if isinstance(row, dict):
            lines.append(f"{label:<{w}s} {row['response']:>9.4f} {row['agreement']:>9.4f}"
                         f" {row['still']:>9.4f}")
    return "\n".join(lines)


def strip(models: dict[str, Predictor], build: str, key: str, states=STRIP_STATES,
          seed: int = 0) -> np.ndarray:
    """A picture of one paired sample: the 6 inputs on top; then, under a line naming
    each column's state, at the camera where the part moves most (one that is no
    input's, where there is one), two rows per model, its RGB and its foreground (grey)
    and part (red) probabilities at `states`, and the truth's two rows last."""
    from artgen.pictures import label_rows, probability_image
    size = next(iter(models.values())).state["config"]["data"]["size"]
    given = inputs_from_build(build, key, size=size, seed=seed)
    every = given.sample
    seen = list(_cameras_at(every["meta"]["views"], states).values())
    if not seen:
        raise DataError(f"{key}: no camera seen at every state of {list(states)} "
                        "(strips need a paired build)")
    first, last = round(states[0], 6), round(states[-1], 6)

    def rank(views: dict[float, int]):
        moved = every["part"][views[first]] ^ every["part"][views[last]]
        return (not set(views.values()) & set(every["inputs"]), int(moved.sum()))
    chosen = [max(seen, key=rank)[round(q, 6)] for q in states]
    rows = {"inputs": np.concatenate(list(given.rgb.permute(0, 2, 3, 1).numpy()), 1),
            "": [f"q = {q:g}" for q in states]}
    for label, predictor in models.items():
        pred = predictor(given, [every["cameras"][i] for i in chosen], list(states))
        rows[label] = np.concatenate([p["rgb"] for p in pred], 1)
        rows[f"{label} parts"] = np.concatenate([probability_image(p["fg"], p["part"])
                                                 for p in pred], 1)
    rows["truth"] = np.concatenate([every["rgb"][i].permute(1, 2, 0).numpy()
                                    for i in chosen], 1)
    rows["truth parts"] = np.concatenate([probability_image(
        every["fg"][i, 0].numpy(), every["part"][i, 0].numpy()) for i in chosen], 1)
    return label_rows(rows, column_width=size)
