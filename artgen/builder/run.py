"""The build driver: plan, resume, hand shards to an executor, keep the manifest.

The output folder's layout is :mod:`artgen.shards.folder`'s. A variant is done when its
key is in index.jsonl or failures.jsonl; a rerun skips done variants, reuses staged
ones and finishes the rest. The driver alone appends to the two logs (each line
written whole and flushed; a torn last line from a kill is cut off on the next start)
and rewrites manifest.json atomically. A build at a URL (`artgen.storage`) works in a
local copy of that folder and publishes to the URL (`artgen.builder.publish`).
"""
from __future__ import annotations

import json
import logging
import shutil
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

from tqdm import tqdm

from artgen import __version__
from artgen.builder.lease import LeaseLost
from artgen.builder.plan import BuildPlan, plan_build
from artgen.builder.recipe import Recipe
from artgen.contract import SCHEMA_VERSION, is_shard_name
from artgen.errors import BuildError, DataError, StorageError, storage_error
from artgen.files import append_jsonl, parse_json, read_jsonl, write_bytes, write_json
from artgen.shards.card import CARD, card_text, fingerprint, is_own_card
from artgen.shards.folder import (
    SPLITS,
    BuildFolder,
    FailureRecord,
    IndexEntry,
    Manifest,
    standing_failures,
)
from artgen.storage import Remote, cache_folder, is_url, local_path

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


#: settings that say where inputs are, not what they are: a resumed build may read the
#: same objects from another path (a relative one, another node's mount point)
LOCATIONS = {"objects.data_root"}


def recipe_changes(old: dict, new: dict, defaults: dict, where: str = "") -> list[str]:
    """The settings in which two recorded recipes differ (LOCATIONS aside). A setting
    the old record lacks was made by an artgen that did not have it, so it behaved as
    the default: it counts as changed only when the new value is not the default."""
    out = []
    for key in sorted(set(old) | set(new)):
        name = f"{where}{key}"
        if name in LOCATIONS:
            continue
        if key not in new:
            out.append(f"{name} is no longer a setting")
        elif key not in old:
            if new[key] != (defaults or {}).get(key):
                out.append(f"{name} = {new[key]!r} is new")
        elif isinstance(old[key], dict) and isinstance(new[key], dict):
            out += recipe_changes(old[key], new[key], (defaults or {}).get(key) or {},
                                  name + ".")
        elif old[key] != new[key]:
            out.append(f"{name}: {old[key]!r} in the folder, {new[key]!r} now")
    return out


#: seconds between two uploads of a URL build's index and failure log
PUBLISH_EVERY_S = 10.0


class Build:
    """Builds `recipe` into `out`: a folder, or an fsspec URL (then in a local copy,
    `self.folder`, published to `self.remote`)."""

    def __init__(self, recipe: Recipe, out: str | Path):
        self.recipe = recipe
        self.remote = Remote(str(out)) if is_url(out) else None
        self.folder = BuildFolder(cache_folder(self.remote.url) if self.remote
                                  else local_path(out))
        self.out = self.folder.path
        self.where = self.remote.shown if self.remote else str(self.out)
        self.card = True             # whether the dataset card is artgen's to write
        self.lease = None            # a URL build's lease while it runs
        self._published = 0.0

    def _claim_folder(self) -> None:
        """Stamp the folder with the recipe (or check a rerun's recipe against it), and
        whether the dataset card is artgen's to write: not over a user's README.md."""
        stamp = self.folder.build_path
        card = not (self.folder.path / CARD).exists()
        record = json.loads(json.dumps({"recipe": self.recipe.record(), "artgen": __version__,
                                        "card": card}))
        if stamp.exists():
            old = parse_json(stamp.read_bytes(), str(stamp))
            if not isinstance(old, dict) or not isinstance(old.get("recipe"), dict):
                raise DataError(f"{stamp}: not an artgen build record (no recipe)")
            defaults = json.loads(json.dumps(Recipe().record()))
            changed = recipe_changes(old["recipe"], record["recipe"], defaults)
            if changed:
                raise BuildError(f"{self.where} holds a build of another recipe "
                                 f"({changed[0]}; see {stamp}); use a new folder")
            self.card = old.get("card", True)
        else:
            write_json(stamp, record)
            self.card = card
            if not card:
                log.warning("%s holds a README.md of its own: no dataset card is written "
                            "(datasets then guesses the splits from file names)", self.out)

    def plan(self) -> BuildPlan:
        return plan_build(self.recipe, self.out)

    def qa_shard(self, shard: str) -> int:
        """Check a finished shard's samples; writes qa/shards/<shard>.json; the number
        of failing samples."""
        from artgen.qa import check_sample
        from artgen.shards.tar import read_tar
        folder = self.folder.qa_dir / "shards"
        folder.mkdir(parents=True, exist_ok=True)
        path = self.folder.shard_path(shard)
        if self.remote:                  # the worker published it and dropped its copy
            path = folder / f".{shard}"
            self.remote.get(shard, path)
        results = {key: [r.record() for r in check_sample(key, members)]
                   for key, members in read_tar(path).items()}
        if self.remote:
            path.unlink()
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
        args = (workers, executor, ray_address, progress, qa, allow_nonempty)
        try:
            return self._run_at_url(*args) if self.remote else self._run_in_folder(*args)
        except OSError as exc:
            full = storage_error(exc, self.out)
            if full is None:
                raise
            raise full from exc

    def _run_in_folder(self, workers: int, executor: str, ray_address: str | None,
                       progress: bool, qa: bool, allow_nonempty: bool) -> BuildSummary:
        if self.out.exists() and not self.out.is_dir():
            raise BuildError(f"{self.out} exists and is not a folder")
        if self.out.is_dir() and not self.folder.build_path.exists():
            self._check_unowned([p.name for p in self.out.iterdir()], allow_nonempty)
        self.out.mkdir(parents=True, exist_ok=True)
        with self.folder.lock():
            self.folder.clean_temporaries()
            self._claim_folder()
            return self._run(workers, executor, ray_address, progress, qa)

    def _check_unowned(self, names: list[str], allow_nonempty: bool) -> None:
        """Refuse a folder (or URL) that holds no build but other entries, unless
        `allow_nonempty`; and always one whose entries a build would overwrite."""
        foreign, taken = self.folder.unowned(names)

        def listed(names: list[str]) -> str:
            return ", ".join(names[:3]) + (", ..." if len(names) > 3 else "")
        if taken:
            raise BuildError(f"{self.where} holds no artgen build ({BuildFolder.BUILD} is "
                             f"missing) but entries named as a build's own ({listed(taken)}):"
                             " they are not artgen's and a build would overwrite them; move "
                             "them or choose a new folder")
        if foreign and not allow_nonempty:
            raise BuildError(f"{self.where} is not empty and holds no artgen build "
                             f"({listed(foreign)}): choose a new folder, or pass "
                             "--allow-nonempty to build beside those files")

    def _run_at_url(self, workers: int, executor: str, ray_address: str | None,
                    progress: bool, qa: bool, allow_nonempty: bool) -> BuildSummary:
        """The build at a URL: the storage checked before anything renders, the URL
        leased, its bookkeeping pulled into the local copy, the run, what it made
        published (each publication and upload only while the lease is this build's)."""
        from artgen.builder.lease import Lease
        from artgen.builder.publish import pull
        remote = self.remote
        remote.check_writable()
        there = remote.entries()
        if BuildFolder.BUILD not in there:
            self._check_unowned(list(there), allow_nonempty)
        self.out.mkdir(parents=True, exist_ok=True)
        with self.folder.lock(), Lease(remote).held() as self.lease:
            pull(remote, self.folder)
            self.folder.clean_temporaries()
            self._claim_folder()
            self._publish([BuildFolder.BUILD])
            return self._run(workers, executor, ray_address, progress, qa)

    def _publish(self, names=None, now: bool = True) -> None:
        """A URL build's bookkeeping to its URL (`now`: else only once every
        PUBLISH_EVERY_S), once its lease is renewed: never after it was lost."""
        if self.remote is None or (not now and time.monotonic() - self._published
                                   < PUBLISH_EVERY_S):
            return
        from artgen.builder.publish import BOOKKEEPING, publish
        self.lease.renew()
        publish(self.remote, self.folder, names or BOOKKEEPING)
        self._published = time.monotonic()

    def _where_of(self, name: str) -> str:
        """A file of the build as messages name it (at a URL: its URL, not the copy)."""
        return f"{self.where}/{name}"

    def _tick(self) -> None:
        """What the executor calls between its steps: a URL build stops there once its
        lease is lost."""
        if self.remote is not None:
            self.lease.check()

    def _run(self, workers: int, executor: str, ray_address: str | None, progress: bool,
             qa: bool) -> BuildSummary:
        plan = self.plan()
        if self.remote:
            from artgen.builder.publish import publish_objects
            publish_objects(self.remote, self.folder)
        self.folder.index_path.touch()          # a build folder has an index, even empty
        folder = self.folder
        index = {e.key: e for e in read_jsonl(folder.index_path, repair=True,
                                               where=self._where_of(folder.INDEX),
                                               parse=IndexEntry.parse)}
        failures = standing_failures(read_jsonl(folder.failures_path, repair=True,
                                                where=self._where_of(folder.FAILURES),
                                                parse=FailureRecord.checked), index)
        retried = {k for k, r in failures.items() if r.get("retry")}
        if retried:
            log.info("%d variants failed for the machine's reasons (a helper lost, a "
                     "worker that hung or died): trying them again", len(retried))
        failures = {k: r for k, r in failures.items() if k not in retried}
        object_failures = [FailureRecord.of(key=o.name, object=o.name, joint="", shard="",
                                            stage="load", error=o.error).record()
                           for o in plan.objects if o.error and o.name not in failures]
        append_jsonl(self.folder.failures_path, object_failures)
        failures.update({r["key"]: r for r in object_failures})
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
                    write_json(self.folder.failed_path(shard, job.key), failures[job.key],
                               indent=None)
        todo = sum(1 for _, jobs in tasks for j in jobs if j.key not in done)
        bar = tqdm(total=len(plan.jobs), initial=len(plan.jobs) - todo, unit="variant",
                   desc=f"build {self.recipe.name}", disable=not progress, smoothing=0.1)
        started = time.perf_counter()
        rendered = 0            # variants this run actually rendered (staged ones are not)
        qa_failing: dict[str, int] = {}

        def on_start(key: str) -> None:
            nonlocal rendered
            rendered += 1

        def on_result(result: dict) -> None:
            new_fail = [r for r in result["failures"] if r["key"] not in failures]
            new_index = [e for e in result["index"] if e.key not in index]
            append_jsonl(self.folder.failures_path, new_fail)
            append_jsonl(self.folder.index_path, [e.record() for e in new_index])
            failures.update({r["key"]: r for r in new_fail})
            index.update({e.key: e for e in new_index})
            shutil.rmtree(self.folder.partial_dir(result["shard"]), ignore_errors=True)
            if qa and result["index"]:
                qa_failing[result["shard"]] = self.qa_shard(result["shard"])
            bar.update(len(new_fail) + len(new_index))
            bar.set_postfix(failed=len(failures), qa_failing=sum(qa_failing.values()),
                            refresh=False)
            self._publish([BuildFolder.INDEX, BuildFolder.FAILURES], now=False)

        try:
            if tasks:
                run_tasks(self.recipe, self.out, tasks, on_result, on_start, self._tick,
                          workers, executor, ray_address,
                          self.remote.url if self.remote else None,
                          self.lease.owner if self.lease else None)
        except (StorageError, OSError) as exc:
            try:                         # say what exists, if the disk still takes it
                self.write_manifest(plan, index, failures)
                if not isinstance(exc, LeaseLost):
                    self._publish()
            except (StorageError, OSError):
                pass
            raise
        finally:
            bar.close()
        seconds = time.perf_counter() - started
        self.write_manifest(plan, index, failures)
        self._publish()
        partial = self.folder.partial_dir()
        if partial.exists() and not any(partial.iterdir()):
            partial.rmdir()
        return BuildSummary(out=self.where, samples=len(index), failures=len(failures),
                            rendered_now=rendered, seconds=seconds,
                            views=self.recipe.plan.total_views,
                            qa_failing=sum(qa_failing.values()) if qa else None)

    def shard_sizes(self) -> dict[str, int]:
        """Shard name -> bytes of the shards written (at the URL: one listing)."""
        if self.remote:
            return {n: b for n, b in self.remote.sizes().items() if is_shard_name(n)}
        return {p.name: p.stat().st_size for p in self.out.iterdir()
                if is_shard_name(p.name) and p.is_file()}

    def write_manifest(self, plan: BuildPlan, index: dict, failures: dict) -> None:
        shards: dict[str, dict] = {}
        for e in index.values():
            s = shards.setdefault(e.shard, {"split": e.split, "samples": 0})
            s["samples"] += 1
        lost = set()                     # indexed, but their shard is gone
        sizes = self.shard_sizes()
        for name, s in shards.items():
            s["bytes"] = sizes.get(name, 0)
            if name not in sizes:
                lost |= {k for k, e in index.items() if e.shard == name}
        missing = len({j.key for j in plan.jobs} - (set(index) - lost) - set(failures))
        splits = {split: {"samples": sum(1 for e in index.values() if e.split == split),
                          "objects": sorted({o.name for o in plan.objects
                                             if o.split == split and not o.error})}
                  for split in SPLITS}
        write_json(self.folder.manifest_path, Manifest(
            schema_version=SCHEMA_VERSION, artgen=__version__, recipe=self.recipe.name,
            seed=self.recipe.seed, views_per_sample=self.recipe.plan.total_views,
            samples=len(index), failures=len(failures), planned=len(plan.jobs),
            missing=missing, complete=missing == 0, splits=splits,
            shards=dict(sorted(shards.items())),
            objects=[{"name": o.name, "category": o.category, "split": o.split,
                      "joints": o.joints, "error": o.error} for o in plan.objects]).record())
        usable = [o for o in plan.objects if not o.error]
        if not self.card:
            return
        written = self.folder.path / CARD
        if written.is_file() and not is_own_card(written.read_text(errors="replace")):
            log.warning("%s was edited since artgen wrote it: left as it is (its splits "
                        "and counts are not updated; delete it to have it written again)",
                        written)
            return
        write_bytes(written, card_text(
            recipe=self.recipe.name, source=self.recipe.objects.source,
            views=self.recipe.plan.total_views, links=self.recipe.render.links,
            splits={s: v["samples"] for s, v in splits.items()},
            categories=dict(Counter(o.category for o in usable)), objects=len(usable),
            artgen_version=__version__, schema_version=SCHEMA_VERSION,
            samples_fingerprint=fingerprint((k, e.sha256) for k, e in index.items()
                                            if k not in lost),
            split_bytes={split: sum(s["bytes"] for s in shards.values()
                                    if s["split"] == split) for split in SPLITS}).encode())


def run_tasks(recipe, out, tasks, on_result, on_start, on_tick, workers: int,
              executor: str, ray_address: str | None, url: str | None = None,
              owner: str | None = None) -> None:
    """Render `tasks` with the executor, `on_tick` called between its steps; `url`: the
    build is published there, under the lease of `owner`."""
    if executor == "local":
        from artgen.builder.local import LocalExecutor
        LocalExecutor(recipe, out, workers, url=url, owner=owner).run(
            tasks, on_result, on_start, on_tick)
    elif executor == "ray":
        from artgen.builder.ray_executor import RayExecutor
        RayExecutor(recipe, out, workers, ray_address, url=url, owner=owner).run(
            tasks, on_result, on_start, on_tick)
    else:
        raise BuildError(f"unknown executor '{executor}' (choose local or ray)")
