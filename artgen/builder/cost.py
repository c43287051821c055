"""What a build will cost, before it runs (`artgen build --dry-run`).

A calibration renders several real jobs of the recipe on its renderer, drawn across
its objects (round robin over categories; within one, from the largest and the
smallest folders on disk in turn), each with the recipe's own views. Per job it
measures apart what a build pays once per object (loading it), once per variant (the
variant's draw, UVs and plan) and once per view (the render, the renderer's scene of
the variant included, and the encoding): one render of the job, after a warm-up render
that starts the renderer, timed stage by stage (a difference of two renders' times,
as before, was lost in a loaded machine's noise at small sizes). Bytes per view are the job's real encodings as a shard stores them (tar
headers and padding included). It also starts one worker process as a build does
(spawn, imports, renderer, texture bank) to measure a worker's start. A job the plan
refuses (a part too small to see) is skipped and said, never the end of the dry run.

`forecast` puts it together with what the census expects of every job
(`Expected`): each job's chance of being planned, and the time a build spends on the
plans it refuses. The cost is a range over the measured jobs, in wall time on
this machine and in CPU time (this process and all its helpers), which is what a farm
pays and what a build on a shared machine is fairly compared with.
"""
from __future__ import annotations

import multiprocessing as mp
import shutil
import statistics
import tarfile
import tempfile
import time
import zlib
from dataclasses import dataclass
from pathlib import Path

import psutil

from artgen.builder.census import Census, JointCounts
from artgen.builder.jobs import Job
from artgen.builder.recipe import Recipe
from artgen.shards.tar import tar_bytes

CALIBRATION_JOBS = 4
#: what a shard adds to its samples' bytes: tar's two end blocks, and its padding to a
#: whole record (half a record on average)
SHARD_TAIL_BYTES = 1024 + tarfile.RECORDSIZE / 2


def cpu_seconds() -> float:
    """CPU seconds of this process, of its finished children and of its live
    descendants (a Blender helper that renders Cycles views is one)."""
    me = psutil.Process()
    t = me.cpu_times()
    total = t.user + t.system + t.children_user + t.children_system
    for child in me.children(recursive=True):
        try:
            c = child.cpu_times()
        except psutil.Error:        # gone since it was listed: counted once reaped
            continue
        total += c.user + c.system + c.children_user + c.children_system
    return total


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

    def seconds(self, loads: float, variants: float, views: int, cpu: bool = False) -> float:
        """What `loads` object loads and `variants` variants of `views` views take at
        this job's rates."""
        load, variant, view = ((self.cpu_load_s, self.cpu_variant_s, self.cpu_view_s) if cpu
                               else (self.load_s, self.variant_s, self.view_s))
        return loads * load + variants * (variant + views * view)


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
class Cost:
    """What a build costs at the rates of every calibrated job (each a `Span`)."""
    variants: float
    views: float
    shards: float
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
class Work:
    """What a build does, in the units a calibration prices: object loads (each shard
    loads its objects), variants rendered, views per variant, worker processes
    started, shards written, and the CPU seconds of work priced elsewhere (planning
    the build, the plan attempts on joints it refuses)."""
    loads: float
    variants: float
    views_per_variant: int
    workers: int = 1
    shards: float = 1.0
    other_s: float = 0.0


@dataclass(frozen=True)
class Calibration:
    measured: list[Measured]
    skipped: list[tuple[str, str]]     # (key, why) of jobs that could not be measured
    startup_s: float = 0.0             # a worker process's start: wall seconds
    cpu_startup_s: float = 0.0         # and CPU seconds

    def cost(self, work: Work) -> Cost:
        """`work`'s cost at each measured job's rates (the other seconds are of one
        thread: wall and CPU alike)."""
        def price(m: Measured, cpu: bool) -> float:
            start = self.cpu_startup_s if cpu else self.startup_s
            return (m.seconds(work.loads, work.variants, work.views_per_variant, cpu)
                    + work.workers * start + work.other_s)
        views = work.variants * work.views_per_variant
        return Cost(
            work.variants, views, work.shards,
            Span.of([price(m, False) for m in self.measured]),
            Span.of([price(m, True) for m in self.measured]),
            Span.of([m.bytes_per_view * views + work.shards * SHARD_TAIL_BYTES
                     for m in self.measured]), len(self.measured))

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
    """Measure up to `n` jobs of `jobs` and a worker's start (see the module
    docstring); `categories`: object name -> category, for drawing them across
    categories."""
    from artgen.builder.shard_worker import ShardWorker
    from artgen.builder.target import FolderTarget
    scratch = tempfile.mkdtemp(prefix="artgen-cal-")
    worker = ShardWorker(recipe, FolderTarget(Path(scratch)))
    measured, skipped, warm = [], [], False
    try:
        for job in candidates(jobs, categories, recipe.seed):
            if len(measured) == n or len(skipped) >= 3 * n:
                break
            try:
                measured.append(_measure(job, worker, warm))
                warm = True
            except Exception as exc:  # noqa: BLE001 - a job that cannot calibrate is said
                text = str(exc).strip() or type(exc).__name__
                skipped.append((job.key, text.splitlines()[0]))
    finally:
        worker.close()
        shutil.rmtree(scratch, ignore_errors=True)
    startup_s, cpu_startup_s = _worker_start(recipe) if measured else (0.0, 0.0)
    return Calibration(measured, skipped, startup_s, cpu_startup_s)


def _start_worker(recipe: Recipe) -> None:
    """What a build's worker process does before its first variant."""
    from artgen.builder.shard_worker import ShardWorker
    from artgen.builder.target import FolderTarget
    worker = ShardWorker(recipe, FolderTarget(Path(tempfile.gettempdir())))
    worker.renderer()
    worker.measurer()
    worker.bank()
    worker.close()


def _worker_start(recipe: Recipe) -> tuple[float, float]:
    """(wall, CPU) seconds of one worker process started as a build starts it."""
    t, c = time.perf_counter(), cpu_seconds()
    proc = mp.get_context("spawn").Process(target=_start_worker, args=(recipe,))
    proc.start()
    proc.join()
    return time.perf_counter() - t, cpu_seconds() - c


def _measure(job: Job, worker, warm: bool) -> Measured:
    """`job`'s rates: its object loaded (timed), then, unless the worker is `warm`, a
    render that starts its renderer and draws its texture bank, then a render timed
    stage by stage: the variant's draw and plan, then its views' render and encoding."""
    t, c = time.perf_counter(), cpu_seconds()
    worker.obj(job.folder)
    load, cpu_load = time.perf_counter() - t, cpu_seconds() - c
    if not warm:
        worker.render_job(job)
    marks: dict[str, tuple[float, float]] = {}
    members, n = worker.render_job(
        job, lambda stage: marks.setdefault(stage, (time.perf_counter(), cpu_seconds())))
    end = time.perf_counter(), cpu_seconds()
    (t_plan, c_plan), (t_views, c_views) = marks["plan"], marks["render"]
    return Measured(job.key, job.object, n, load, t_views - t_plan, (end[0] - t_views) / n,
                    cpu_load, c_views - c_plan, (end[1] - c_views) / n,
                    tar_bytes(members) / n)


@dataclass(frozen=True)
class Expected:
    """What a build is expected to make of its planned jobs: each job's chance of being
    planned (`Census.job_chances`; 1 without a census), the jobs known to plan (those
    a calibration may render), and the CPU seconds its workers spend on the plans
    they refuse."""
    weight: dict[str, float]
    measurable: list[Job]
    refusing_s: float = 0.0
    counts: JointCounts | None = None

    @classmethod
    def of(cls, jobs: list[Job], census: Census | None = None) -> "Expected":
        if census is None:
            return cls({j.key: 1.0 for j in jobs}, list(jobs))
        ok, _ = census.plannable()
        chance, refusing_s = census.job_chances(jobs)
        return cls(chance, [j for j in jobs if (j.object, j.joint) in ok and chance[j.key]],
                   refusing_s, census.joint_counts())

    def variants(self, jobs: list[Job]) -> float:
        return sum(self.weight[j.key] for j in jobs)


#: a plan of at most this many jobs has every job's plan checked by the dry run's census
#: (a larger one, variant 0 of every target joint)
CHECK_EVERY_JOB = 400


def censused(plan) -> list:
    """The plan's objects a dry run's census checks (those with target joints)."""
    if plan.recipe.objects.source == "static":
        return []
    return [o for o in plan.objects if not o.error and o.joints]


def expect(plan, workers: int = 1, census_dir: str | None = None,
           passes: int | None = None, progress: bool = False
           ) -> tuple[Census | None, Expected]:
    """The census of `plan`'s objects (every job's plan checked when the plan has at
    most CHECK_EVERY_JOB jobs, else variant 0 of every target joint, `passes` label
    passes at most an object) and what it says the build will make; no census without objects to
    check."""
    from artgen.builder.census import run_census
    objects = censused(plan)
    if not objects:
        return None, Expected.of(plan.jobs)
    recipe = plan.recipe
    census = run_census(recipe.objects.data_root, recipe, census_dir, workers=workers,
                        folders=[o.folder for o in objects], progress=progress,
                        passes=passes,
                        variants=recipe.variants.per_joint
                        if len(plan.jobs) <= CHECK_EVERY_JOB else 1)
    return census, Expected.of(plan.jobs, census)


def timed_plan(recipe: Recipe, out) -> tuple:
    """`plan_build(recipe, out)` and the CPU seconds it took (a build plans too)."""
    from artgen.builder.jobs import plan_build
    started = cpu_seconds()
    plan = plan_build(recipe, out)
    return plan, cpu_seconds() - started


def build_work(plan, expected: Expected, workers: int, scale: int = 1,
               planning_s: float = 0.0) -> Work:
    """What building `plan` does (the plan holding one of every `scale` objects of the
    build: a procedural probe); `planning_s`: CPU seconds the plan took to make."""
    def at_least_one(jobs):
        left = 1.0
        for j in jobs:
            left *= 1.0 - expected.weight[j.key]
        return 1.0 - left
    shards = scale * sum(at_least_one(jobs) for jobs in plan.shards.values())
    loads = scale * len({(j.shard, j.object) for j in plan.jobs})
    return Work(loads, scale * expected.variants(plan.jobs), plan.recipe.plan.total_views,
                min(workers, max(1, round(scale * len(plan.shards)))), shards,
                scale * (planning_s + expected.refusing_s))


def forecast(plan, expected: Expected, workers: int, scale: int = 1,
             planning_s: float = 0.0, jobs: int = CALIBRATION_JOBS
             ) -> tuple[Calibration, Cost | None]:
    """The dry run's calibration and cost of building `plan` with `workers`
    workers (None when no job could be measured); see `build_work`."""
    categories = {o.name: o.category for o in plan.objects}
    cal = calibrate(plan.recipe, expected.measurable, categories, jobs)
    if not cal.measured:
        return cal, None
    return cal, cal.cost(build_work(plan, expected, workers, scale, planning_s))
