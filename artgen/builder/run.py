"""The build driver: plan, resume, hand shards to an executor, keep the manifest.

The output folder's layout is :mod:`artgen.shards.folder`'s. A variant is done when its
key is in index.jsonl or failures.jsonl; a rerun skips done variants, reuses staged
ones and finishes the rest. The driver alone appends to the two logs (each line
written whole and flushed; a torn last line from a kill is cut off on the next start)
and rewrites manifest.json atomically. Where the build is written, a folder or a URL,
is its target (`artgen.builder.target`): the driver works in the target's folder and
leaves publishing to it.
"""
from __future__ import annotations

import logging
import shutil
import time
from dataclasses import dataclass
from pathlib import Path

from tqdm import tqdm

from artgen.builder.bookkeeping import claim, manifest_of, write_card
from artgen.builder.jobs import BuildPlan, plan_build
from artgen.builder.lease import LeaseLost
from artgen.builder.recipe import Recipe
from artgen.builder.shard_worker import ShardResult
from artgen.builder.target import FolderTarget, open_target
from artgen.errors import BuildError, StorageError, storage_error
from artgen.files import append_jsonl, read_jsonl, write_json
from artgen.shards.records import (
    FailureRecord,
    IndexEntry,
    standing_failures,
)
from artgen.shards.staging import Staging

log = logging.getLogger(__name__)


@dataclass(kw_only=True)
class BuildSummary:
    out: str
    samples: int
    failures: int
    rendered_now: int
    seconds: float
    views: int
    qa_failing: int | None = None     # samples failing QA (builds run with qa=True)

    def line(self) -> str:
        rate = self.rendered_now * self.views / self.seconds if self.seconds else 0.0
        qa = ("" if self.qa_failing is None else
              f"; QA of this run's shards: {self.qa_failing} failing samples (qa/shards/)")
        return (f"{self.samples} samples in {self.out} ({self.failures} failed); this run "
                f"rendered {self.rendered_now} variants in {self.seconds:.1f}s "
                f"({rate:.1f} views/s){qa}")


class Build:
    """Builds `recipe` into `out`: a folder, or an fsspec URL (then in the target's
    local copy, `self.folder`)."""

    def __init__(self, recipe: Recipe, out: str | Path | FolderTarget):
        self.recipe = recipe
        self.target = out if isinstance(out, FolderTarget) else open_target(out)
        self.folder = self.target.folder
        self.out = self.folder.path
        self.where = self.target.where
        self.card = True             # whether the dataset card is artgen's to write

    def write_manifest(self, plan: BuildPlan, index: dict, failures: dict) -> None:
        """The manifest (and the dataset card, where it is artgen's) of the records."""
        manifest, lost = manifest_of(self.recipe, plan, index, failures,
                                     self.target.shard_sizes())
        write_json(self.folder.manifest_path, manifest.record())
        if self.card:
            write_card(self.folder, self.recipe, manifest, index, lost)

    def plan(self) -> BuildPlan:
        return plan_build(self.recipe, self.out)

    def qa_shard(self, shard: str) -> int:
        """Check a finished shard's samples; writes qa/shards/<shard>.json; the number
        of failing samples."""
        from artgen.qa import check_sample
        from artgen.shards.tar import read_tar
        folder = self.folder.qa_dir / "shards"
        folder.mkdir(parents=True, exist_ok=True)
        with self.target.shard_file(shard) as path:
            results = {key: [r.record() for r in check_sample(key, members)]
                       for key, members in read_tar(path).items()}
        write_json(folder / f"{shard}.json", results)
        return sum(1 for rs in results.values() if not all(r["passed"] for r in rs))

    def run(self, workers: int = 1, executor: str = "local", ray_address: str | None = None,
            progress: bool = True, qa: bool = False, allow_nonempty: bool = False
            ) -> BuildSummary:
        """Build what is not built yet. One build at a time holds the folder (a second is
        refused with FolderBusy); a full disk or an unwritable folder stops the build with
        a StorageError, recording nothing as failed, and a rerun finishes the work. A
        non-empty folder that holds no build is refused unless `allow_nonempty` (its
        files are then left as they are)."""
        try:
            with self.target.begin(lambda names: self._check_unowned(names, allow_nonempty)):
                self.card = claim(self.folder, self.recipe, self.where)
                self.target.publish((Staging.BUILD,))
                return self._run(workers, executor, ray_address, progress, qa)
        except OSError as exc:
            full = storage_error(exc, self.out)
            if full is None:
                raise
            raise full from exc

    def _check_unowned(self, names: list[str], allow_nonempty: bool) -> None:
        """Refuse a folder (or URL) that holds no build but other entries, unless
        `allow_nonempty`; and always one whose entries a build would overwrite."""
        foreign, taken = self.folder.unowned(names)

        def listed(names: list[str]) -> str:
            return ", ".join(names[:3]) + (", ..." if len(names) > 3 else "")
        if taken:
            raise BuildError(f"{self.where} holds no artgen build ({Staging.BUILD} is "
                             f"missing) but entries named as a build's own ({listed(taken)}):"
                             " they are not artgen's and a build would overwrite them; move "
                             "them or choose a new folder")
        if foreign and not allow_nonempty:
            raise BuildError(f"{self.where} is not empty and holds no artgen build "
                             f"({listed(foreign)}): choose a new folder, or pass "
                             "--allow-nonempty to build beside those files")

    def _where_of(self, name: str) -> str:
        """A file of the build as messages name it (at a URL: its URL, not the copy)."""
        return f"{self.where}/{name}"

    def _run(self, workers: int, executor: str, ray_address: str | None, progress: bool,
             qa: bool) -> BuildSummary:
        plan = self.plan()
        self.target.publish_objects()
        self.folder.index_path.touch()          # a build folder has an index, even empty
        folder = self.folder
        index = {e.key: e for e in read_jsonl(folder.index_path, repair=True,
                                               where=self._where_of(folder.INDEX),
                                               parse=IndexEntry.parse)}
        failures = standing_failures(read_jsonl(folder.failures_path, repair=True,
                                                where=self._where_of(folder.FAILURES),
                                                parse=FailureRecord.parse), index)
        retried = {k for k, r in failures.items() if r.retry}
        if retried:
            log.info("%d variants failed for the machine's reasons (a helper lost, a "
                     "worker that hung or died): trying them again", len(retried))
        failures = {k: r for k, r in failures.items() if k not in retried}
        object_failures = [FailureRecord.of(key=o.name, object=o.name, joint="", shard="",
                                            stage="load", error=o.error)
                           for o in plan.objects if o.error and o.name not in failures]
        append_jsonl(self.folder.failures_path, [r.record() for r in object_failures])
        failures.update({r.key: r for r in object_failures})
        done = set(index) | set(failures)
        tasks = []
        for shard, jobs in plan.shards.items():
            if all(j.key in done for j in jobs):
                shutil.rmtree(self.folder.partial_dir(shard), ignore_errors=True)
                continue
            tasks.append((shard, jobs))
            for job in jobs:          # a retried shard's other failures stand: not redone
                if job.key in failures and not self.folder.failed_path(shard, job.key).exists():
                    self.folder.partial_dir(shard).mkdir(parents=True, exist_ok=True)
                    write_json(self.folder.failed_path(shard, job.key),
                               failures[job.key].record(), indent=None)
        todo = sum(1 for _, jobs in tasks for j in jobs if j.key not in done)
        bar = tqdm(total=len(plan.jobs), initial=len(plan.jobs) - todo, unit="variant",
                   desc=f"build {self.recipe.name}", disable=not progress, smoothing=0.1)
        started = time.perf_counter()
        rendered = 0            # variants this run actually rendered (staged ones are not)
        qa_failing: dict[str, int] = {}

        def on_start(key: str) -> None:
            nonlocal rendered
            rendered += 1

        def on_result(result: ShardResult) -> None:
            new_fail = [r for r in result.failures if r.key not in failures]
            new_index = [e for e in result.index if e.key not in index]
            append_jsonl(self.folder.failures_path, [r.record() for r in new_fail])
            append_jsonl(self.folder.index_path, [e.record() for e in new_index])
            failures.update({r.key: r for r in new_fail})
            index.update({e.key: e for e in new_index})
            shutil.rmtree(self.folder.partial_dir(result.shard), ignore_errors=True)
            if qa and result.index:
                qa_failing[result.shard] = self.qa_shard(result.shard)
            bar.update(len(new_fail) + len(new_index))
            bar.set_postfix(failed=len(failures), qa_failing=sum(qa_failing.values()),
                            refresh=False)
            self.target.publish((Staging.INDEX, Staging.FAILURES), now=False)

        try:
            if tasks:
                run_tasks(self.recipe, self.target, tasks, on_result, on_start, workers,
                          executor, ray_address)
        except (StorageError, OSError) as exc:
            try:                         # say what exists, if the disk still takes it
                self.write_manifest(plan, index, failures)
                if not isinstance(exc, LeaseLost):
                    self.target.publish()
            except (StorageError, OSError):
                pass
            raise
        finally:
            bar.close()
        seconds = time.perf_counter() - started
        self.write_manifest(plan, index, failures)
        self.target.publish()
        partial = self.folder.partial_dir()
        if partial.exists() and not any(partial.iterdir()):
            partial.rmdir()
        shutil.rmtree(self.folder.maps_dir, ignore_errors=True)   # every plan is drawn
        return BuildSummary(out=self.where, samples=len(index), failures=len(failures),
                            rendered_now=rendered, seconds=seconds,
                            views=self.recipe.plan.total_views,
                            qa_failing=sum(qa_failing.values()) if qa else None)

def run_tasks(recipe: Recipe, target: FolderTarget, tasks, on_result, on_start,
              workers: int, executor: str, ray_address: str | None) -> None:
    """Render `tasks` with the executor into `target`, whose lease (if any) is checked
    between the executor's steps."""
    if executor == "local":
        from artgen.builder.local import LocalExecutor
        LocalExecutor(recipe, target, workers).run(tasks, on_result, on_start,
                                                   target.check_held)
    elif executor == "ray":
        from artgen.builder.ray_executor import RayExecutor
        RayExecutor(recipe, target, workers, ray_address).run(tasks, on_result, on_start,
                                                              target.check_held)
    else:
        raise BuildError(f"unknown executor '{executor}' (choose local or ray)")
