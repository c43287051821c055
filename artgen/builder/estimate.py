"""What a build will cost, before it runs (`artgen build --dry-run`)."""
from __future__ import annotations

import copy
import shutil
import tempfile
import time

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
        members = worker.render_job(job)
        seconds = (time.perf_counter() - t0) / cal.plan.total_views
        return seconds, sum(map(len, members.values())) / cal.plan.total_views
    finally:
        worker.close()
        shutil.rmtree(scratch, ignore_errors=True)
