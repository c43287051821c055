"""What a build worker does with one shard: render its variants, write the shard.

Every finished variant is staged first (``.partial/<shard>/<key>.tar``, written
atomically), and a variant that fails leaves ``<key>.failed.json`` (stage, error,
traceback tail): a worker that is killed loses at most the variant it was rendering,
and a rerun renders nothing twice. When every variant of the shard is staged or
failed, the shard tar is written (temporary name, renamed) and the index entries and
failures go back to the driver, which owns the manifest and removes the staging.

A worker keeps its loaded objects and its renderer between shards (a renderer's
scene and GL context, or a Blender worker, are expensive to start).
"""
from __future__ import annotations

import logging
import time
import traceback
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Callable

from artgen.builder.jobs import Job
from artgen.builder.recipe import Recipe
from artgen.contract import Provenance
from artgen.errors import HelperLost, storage_error
from artgen.host import check_memory
from artgen.files import parse_json, write_json
from artgen.shards.records import FailureRecord, IndexEntry
from artgen.shards.staging import Staging
from artgen.shards.tar import ShardError, read_tar, read_whole, sample_sha256, write_tar

if TYPE_CHECKING:
    from artgen.builder.target import FolderTarget

log = logging.getLogger(__name__)


@dataclass(kw_only=True)
class ShardResult:
    """What a finished shard gives back to the driver: its index entries and failure
    records, and the variants rendered for it (the Ray executor reports them late)."""

    shard: str
    index: list[IndexEntry]
    failures: list[FailureRecord]
    rendered: list[str] = field(default_factory=list)


class ShardWorker:
    """Renders shards of one recipe; reuses objects, texture bank, renderer and the
    renderer that measures plans (the same one when the backend measures)."""

    def __init__(self, recipe: Recipe, target: "FolderTarget"):
        self.recipe = recipe
        self.target = target
        self.folder = target.folder
        self._objects: dict[str, object] = {}
        self._renderer = None
        self._measurer = None
        self._bank = None
        self._bank_ready = False

    # -- cached parts -------------------------------------------------------------------
    def obj(self, folder: str):
        from artgen.builder.jobs import load_entry
        if folder not in self._objects:
            if len(self._objects) >= 4:
                self._objects.pop(next(iter(self._objects)))
            self._objects[folder] = load_entry(folder, self.recipe)
        return self._objects[folder]

    def bank(self):
        if not self._bank_ready:
            from artgen.assets.textures import TextureBank
            kind = self.recipe.variants.textures
            if kind == "dataset":
                kind = f"dataset:{self.recipe.objects.data_root}"
            self._bank = TextureBank.from_spec(kind, self.recipe.seed)
            self._bank_ready = True
        return self._bank

    def renderer(self):
        if self._renderer is None:
            from artgen.render import get_renderer
            self._renderer = get_renderer(self.recipe.render.backend,
                                          **self.recipe.render.settings)
        return self._renderer

    def measurer(self):
        """The renderer that measures plans (see `measurer_for`), kept for the
        worker's life."""
        if self._measurer is None:
            from artgen.render import measurer_for
            self._measurer = measurer_for(self.renderer())
            self._measurer.map_folder = self.folder.maps_dir
        return self._measurer

    def close(self) -> None:
        for r in {id(r): r for r in (self._renderer, self._measurer) if r}.values():
            r.close()
        self._renderer = self._measurer = None

    # -- one variant --------------------------------------------------------------------
    def render_job(self, job: Job, lap: Callable[[str], None] = lambda stage: None
                   ) -> tuple[dict[str, bytes], int]:
        """The sample's members and its view count; raises with `.stage` set on the
        exception. `lap(stage)` is called as each stage begins (the calibration times
        them)."""
        from artgen.builder.draw import draw_variant
        stage, r = "load", self.recipe

        def begin(name: str) -> None:
            nonlocal stage
            stage = name
            lap(name)
        check_memory(r.plan.variant_bytes, f"{r.plan.total_views} views of "
                     f"{r.plan.camera.width}x{r.plan.camera.height}")
        try:
            begin("load")
            obj = self.obj(self.target.object_folder(job))
            begin("plan")
            variant, plan = draw_variant(obj, job.joint, job.index, r.seed,
                                         r.variants.augment_config(), self.bank(),
                                         r.joints.others, r.plan, self.measurer())
            begin("render")
            views = self.renderer().render(
                variant, plan, provenance=Provenance(job.source, job.split, self.recipe.name))
            begin("encode")
            return views.all_members(self.recipe.render.links), len(views)
        except Exception as exc:
            exc.stage = stage
            raise

    # -- one shard ----------------------------------------------------------------------
    def run_shard(self, shard: str, jobs: list[Job],
                  on_start: Callable[[str], None] = lambda key: None) -> ShardResult:
        """Render what is not staged yet, then write the shard and ship it to the
        target; returns the result."""
        folder = self.folder
        folder.partial_dir(shard).mkdir(parents=True, exist_ok=True)
        self.target.fetch_shard(shard)       # a written shard that a retry rewrites
        stage_written(folder, shard, jobs)
        for job in jobs:
            if folder.staged_views(shard, job.key) is not None \
                    or folder.failed_path(shard, job.key).exists():
                continue
            on_start(job.key)
            cpu = time.process_time()
            try:
                members, views = self.render_job(job)
            except Exception as exc:
                full = storage_error(exc, self.folder.path)
                if full:                 # the machine's problem, not the variant's
                    raise full from exc
                record_failure(folder, job, getattr(exc, "stage", "render"), exc,
                               traceback.format_exc(),
                               cpu_seconds=time.process_time() - cpu)
                continue
            folder.stage(shard, job.key, members, views)
        result = finish_shard(self.folder, shard, jobs)
        self.target.ship(shard)
        return result


def record_failure(folder: Staging, job: Job, stage: str, error: BaseException | str,
                   trace: str = "", stderr: str = "", retry: bool | None = None,
                   cpu_seconds: float = 0.0) -> None:
    """Stage `job`'s failure record; ``retry``: the machine's trouble (a helper lost,
    a worker that hung or died), which a rerun tries again (default: whether `error`
    is a HelperLost); `cpu_seconds`: what the worker spent on the variant."""
    record = FailureRecord.of(
        key=job.key, object=job.object, joint=job.joint, shard=job.shard, stage=stage,
        error=error, trace=trace, stderr=stderr, cpu_seconds=cpu_seconds,
        retry=isinstance(error, HelperLost) if retry is None else retry)
    write_json(folder.failed_path(job.shard, job.key), record.record(), indent=None)


def count_lost_attempt(folder: Staging, shard: str, jobs: list[Job], key: str | None,
                       attempts: dict[str, int], retries: int, why: str,
                       stderr: str = "") -> bool:
    """A worker hung or died on `key` (None: on the shard's next unfinished variant, or
    writing the shard when none is left): count the attempt and, past `retries`,
    record the variant (or every variant of the shard not yet recorded) as failed, so
    the requeued shard skips it. Whether to requeue the shard: not once every variant
    is recorded as failed (the executor then finishes it with `finish_shard`, and a
    worker that dies before it looks at its variants is never respawned forever).
    Shared by the executors."""
    def recorded(j: Job) -> bool:
        return folder.failed_path(shard, j.key).exists()

    if key is None:
        key = next((j.key for j in jobs if folder.staged_views(shard, j.key) is None
                    and not recorded(j)), None)
    counter = key if key is not None else f"shard:{shard}"
    attempts[counter] = attempts.get(counter, 0) + 1
    if attempts[counter] > retries:
        folder.partial_dir(shard).mkdir(parents=True, exist_ok=True)
        lost = [j for j in jobs if j.key == key] if key is not None else \
            [j for j in jobs if not recorded(j)]
        what = "" if key is not None else " writing the shard"
        for job in lost:
            record_failure(folder, job, "render",
                           f"{why}{what} ({attempts[counter]} attempts)", stderr=stderr,
                           retry=True)
    return not all(recorded(j) for j in jobs)


def stage_written(folder: Staging, shard: str, jobs: list[Job]) -> None:
    """Stage the samples a written shard already holds (a rerun that retries one of
    its variants renders only that one; the others keep their bytes and checksums).
    A shard that is not whole (cut short, corrupt, not a tar) gives nothing back: its
    samples are rendered again, and the shard written anew replaces it."""
    path = folder.shard_path(shard)
    if not path.is_file():
        return
    wanted = {j.key for j in jobs}
    try:
        samples = read_whole(path)
    except ShardError as exc:
        log.warning("%s; its samples are rendered again", exc)
        return
    for key, (meta, members) in samples.items():
        if key in wanted and folder.staged_views(shard, key) is None:
            folder.stage(shard, key, members, len(meta["views"]))


def finish_shard(folder: Staging, shard: str, jobs: list[Job]) -> ShardResult:
    """Write the shard from its staged samples (all must be staged or failed)."""
    samples, index, failures = [], [], []
    for job in jobs:
        failed = folder.failed_path(shard, job.key)
        if failed.exists():
            failures.append(FailureRecord.parse(parse_json(failed.read_bytes(), str(failed)),
                                                str(failed)))
            continue
        members = read_tar(folder.staged_path(shard, job.key))[job.key]
        samples.append((job.key, members))
        index.append(IndexEntry(key=job.key, shard=shard, split=job.split, object=job.object,
                                joint=job.joint, index=job.index,
                                views=folder.staged_views(shard, job.key),
                                sha256=sample_sha256(members)))
    if samples:
        write_tar(folder.shard_path(shard), samples)
    return ShardResult(shard=shard, index=index, failures=failures)
