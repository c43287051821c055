"""What a build will cost, before it runs (`artgen build --dry-run`)."""
from __future__ import annotations

import copy
import os
import shutil
import tempfile
import time
from dataclasses import dataclass

from artgen.builder.plan import Job
from artgen.builder.recipe import Recipe


def seconds_per_view(recipe: Recipe, job: Job, views: int = 4) -> tuple[float, float]:
    """(seconds, shard bytes) per view of the recipe's renderer on one real variant: a
    short render (at most `views` cameras, two states of a paired plan) after a
    warm-up one."""
    from artgen.builder.shard_worker import ShardWorker
    cal = copy.deepcopy(recipe)
    cal.plan.views = min(cal.plan.views, views)
    if cal.plan.mode == "paired":
        cal.plan.states = cal.plan.states[:2]
    scratch = tempfile.mkdtemp(prefix="artgen-cal-")
    worker = ShardWorker(cal, scratch)
    try:
        worker.render_job(job)                       # warm up: load, scene, worker start
        t0 = time.perf_counter()
        members, rendered = worker.render_job(job)
        seconds = (time.perf_counter() - t0) / rendered
        return seconds, sum(map(len, members.values())) / rendered
    finally:
        worker.close()
        shutil.rmtree(scratch, ignore_errors=True)


@dataclass(frozen=True)
class Estimate:
    """What `views` views of a recipe cost on a farm, from one calibration render on
    this machine (`seconds_per_view` with all of its `cores` busy)."""
    views: int
    seconds_per_view: float
    bytes_per_view: float
    cores: int

    @property
    def bytes(self) -> float:
        return self.bytes_per_view * self.views

    @property
    def core_hours(self) -> float:
        return self.seconds_per_view * self.views * self.cores / 3600

    def minutes(self, workers: int) -> float:
        """Wall minutes on this machine with `workers` workers."""
        return self.seconds_per_view * self.views / max(1, workers) / 60

    def scaled(self, views: int) -> "Estimate":
        """The same rates for another number of views."""
        return Estimate(views, self.seconds_per_view, self.bytes_per_view, self.cores)


def estimate(recipe: Recipe, job: Job, views: int) -> Estimate:
    """`views` views of `recipe` at the rate measured on `job` (`seconds_per_view`)."""
    seconds, per_view_bytes = seconds_per_view(recipe, job)
    return Estimate(views, seconds, per_view_bytes, os.cpu_count() or 1)
