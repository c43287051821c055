"""What a build will cost, before it runs (`artgen build --dry-run`).

A calibration renders several real jobs of the recipe on its renderer, drawn across
its objects (round robin over categories; within one, from the largest and the
smallest folders on disk in turn), each with the recipe's own views. Per job it
measures apart what a build pays once per object (loading it), once per variant (the
variant's draw, UVs, scene and plan) and once per view: the job is rendered at its
full view count and at a quarter of it, after a warm-up render that starts the
renderer. Bytes per view come from the job's real encodings. A job the plan refuses
(a part too small to see) is skipped and said, never the end of the dry run. The
estimate is a range over the measured jobs, in wall time on this machine and in CPU
time (this process and its helpers), which is what a farm pays and what a build on a
shared machine is fairly compared with.
"""
from __future__ import annotations

import copy
import resource
import shutil
import statistics
import tempfile
import time
import zlib
from dataclasses import dataclass
from pathlib import Path

from artgen.builder.plan import Job
from artgen.builder.recipe import Recipe

CALIBRATION_JOBS = 4


def cpu_seconds() -> float:
    """CPU seconds of this process and of its finished children (xatlas, Blender)."""
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    return time.process_time() + children.ru_utime + children.ru_stime


@dataclass(frozen=True)
class Measured:
    """One calibrated job: seconds (wall, and CPU) per object load, per variant and
    per view, and its shard bytes per view."""
    key: str
    object: str
    views: int
    load_s: float
    variant_s: float
    view_s: float
    cpu_load_s: float
    cpu_variant_s: float
    cpu_view_s: float
    bytes_per_view: float

    def seconds(self, objects: int, variants: float, views: int, cpu: bool = False) -> float:
        """What a build of `variants` variants of `views` views over `objects` objects
        would take at this job's rates."""
        load, variant, view = ((self.cpu_load_s, self.cpu_variant_s, self.cpu_view_s) if cpu
                               else (self.load_s, self.variant_s, self.view_s))
        return objects * load + variants * (variant + views * view)


@dataclass(frozen=True)
class Span:
    """A figure over the calibrated jobs: their mean, lowest and highest."""
    mean: float
    low: float
    high: float

    @classmethod
    def of(cls, values: list[float]) -> "Span":
        return cls(statistics.fmean(values), min(values), max(values))

    def text(self, scale: float = 1.0, fmt: str = ".3g", show=None) -> str:
        """ "mean (low-high)", each scaled and formatted (or shown by `show`)."""
        show = show or (lambda x: f"{x:{fmt}}")
        m, lo, hi = (show(x * scale) for x in (self.mean, self.low, self.high))
        return f"{m} ({lo}-{hi})" if hi != lo else m


@dataclass(frozen=True)
class Estimate:
    """What a build costs at the rates of every calibrated job (each a `Span`)."""
    variants: float
    views: float
    objects: int
    seconds: Span               # wall seconds with one worker on this machine
    cpu_seconds: Span           # CPU seconds: core-hours on a farm
    bytes: Span
    jobs: int                   # calibrated jobs the spans are over

    def minutes(self, workers: int) -> Span:
        """Wall minutes on this machine with `workers` workers."""
        k = 60 * max(1, workers)
        return Span(self.seconds.mean / k, self.seconds.low / k, self.seconds.high / k)

    @property
    def core_hours(self) -> Span:
        s = self.cpu_seconds
        return Span(s.mean / 3600, s.low / 3600, s.high / 3600)


@dataclass(frozen=True)
class Calibration:
    measured: list[Measured]
    skipped: list[tuple[str, str]]     # (key, why) of jobs that could not be measured

    def estimate(self, variants: float, objects: int, views_per_variant: int,
                 refusing_s: float = 0.0) -> Estimate:
        """The build's cost at each measured job's rates; `refusing_s`: the seconds its
        workers spend on variants the plan refuses (one thread: wall and CPU alike)."""
        m = self.measured
        return Estimate(
            variants, variants * views_per_variant, objects,
            Span.of([x.seconds(objects, variants, views_per_variant) + refusing_s
                     for x in m]),
            Span.of([x.seconds(objects, variants, views_per_variant, cpu=True) + refusing_s
                     for x in m]),
            Span.of([x.bytes_per_view * variants * views_per_variant for x in m]), len(m))

    @property
    def bytes_per_view(self) -> Span:
        return Span.of([x.bytes_per_view for x in self.measured])

    @property
    def view_s(self) -> Span:
        return Span.of([x.view_s for x in self.measured])


def _folder_bytes(folder: str) -> int:
    return sum(p.stat().st_size for p in Path(folder).rglob("*") if p.is_file())


def candidates(jobs: list[Job], categories: dict[str, str], seed: int) -> list[Job]:
    """One job per object, in the order calibration tries them: round robin over the
    categories (in a seeded order), each category's objects taken from its largest and
    smallest folders on disk in turn."""
    first: dict[str, Job] = {}
    for j in jobs:
        first.setdefault(j.object, j)
    by_category: dict[str, list[Job]] = {}
    for j in first.values():
        by_category.setdefault(categories.get(j.object, ""), []).append(j)
    queues = []
    for cat in sorted(by_category, key=lambda c: (zlib.crc32(f"{seed}:{c}".encode()), c)):
        ranked = sorted(by_category[cat], key=lambda j: (-_folder_bytes(j.folder), j.object))
        queues.append([ranked.pop(0) if k % 2 == 0 else ranked.pop()
                       for k in range(len(ranked))])
    return [q[r] for r in range(max(map(len, queues), default=0)) for q in queues
            if r < len(q)]


def calibrate(recipe: Recipe, jobs: list[Job], categories: dict[str, str],
              n: int = CALIBRATION_JOBS) -> Calibration:
    """Measure up to `n` jobs of `jobs` (see the module docstring); `categories`: object
    name -> category, for drawing them across categories."""
    from artgen.builder.shard_worker import ShardWorker
    small = copy.deepcopy(recipe)
    small.plan.views = max(1, recipe.plan.views // 4)
    scratch = tempfile.mkdtemp(prefix="artgen-cal-")
    full_worker, small_worker = ShardWorker(recipe, scratch), ShardWorker(small, scratch)
    measured, skipped, warm = [], [], False
    try:
        for job in candidates(jobs, categories, recipe.seed):
            if len(measured) == n or len(skipped) >= 3 * n:
                break
            try:
                measured.append(_measure(job, full_worker, small_worker, warm))
                warm = True
            except Exception as exc:  # noqa: BLE001 - a job that cannot calibrate is said
                text = str(exc).strip() or type(exc).__name__
                skipped.append((job.key, text.splitlines()[0]))
    finally:
        full_worker.close()
        small_worker.close()
        shutil.rmtree(scratch, ignore_errors=True)
    return Calibration(measured, skipped)


def _measure(job: Job, full, small, warm: bool) -> Measured:
    """`job`'s rates: its object loaded (timed), then, unless the workers are `warm`, a
    render by each that starts its renderer and draws its texture bank, then the timed
    renders at a quarter and at all of its views."""
    t, c = time.perf_counter(), cpu_seconds()
    small.obj(small.object_folder(job))
    load, cpu_load = time.perf_counter() - t, cpu_seconds() - c
    full.obj(full.object_folder(job))
    if not warm:
        small.render_job(job)
        full.render_job(job)
    t, c = time.perf_counter(), cpu_seconds()
    _, m = small.render_job(job)
    t_small, c_small = time.perf_counter() - t, cpu_seconds() - c
    t, c = time.perf_counter(), cpu_seconds()
    members, n = full.render_job(job)
    t_full, c_full = time.perf_counter() - t, cpu_seconds() - c

    def split(small_s: float, full_s: float) -> tuple[float, float]:
        view = (full_s - small_s) / (n - m) if n > m else full_s / n
        return max(0.0, small_s - m * view) if n > m else 0.0, max(view, 0.0)
    variant_s, view_s = split(t_small, t_full)
    cpu_variant_s, cpu_view_s = split(c_small, c_full)
    return Measured(job.key, job.object, n, load, variant_s, view_s, cpu_load,
                    cpu_variant_s, cpu_view_s, sum(map(len, members.values())) / n)
