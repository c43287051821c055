"""A build's output folder, the one place that knows its layout::

    build.json        the recipe this folder is built from (a rerun must match it)
    manifest.json     summary: counts per split, shards, objects and their splits
    index.jsonl       one line per finished sample: key, shard, split, sha256, ...
    failures.jsonl    one line per failed variant or object: stage, error, tails
    {split}-{i:06d}.tar
    objects/          generated procedural objects (procedural recipes)
    qa/               QA reports (artgen qa, build --qa)
    .partial/ .logs/  staging of unfinished shards, worker logs

The index is the single truth of what exists. Readers here never modify the folder
(a torn last log line is skipped, not cut off); the build driver alone writes it.
"""
from __future__ import annotations

import fcntl
import json
import os
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

from artgen.errors import DataError, FolderBusy
from artgen.files import read_jsonl
from artgen.shards.tar import iter_shard, read_tar

SPLITS = ("train", "test", "heldout")


class BuildFolder:
    BUILD = "build.json"
    MANIFEST = "manifest.json"
    INDEX = "index.jsonl"
    FAILURES = "failures.jsonl"
    PARTIAL = ".partial"
    LOGS = ".logs"
    LOCK = ".lock"

    def __init__(self, path: str | Path):
        self.path = Path(path)

    def __repr__(self) -> str:
        return f"BuildFolder({str(self.path)!r})"

    # -- files ------------------------------------------------------------------------
    @property
    def index_path(self) -> Path:
        return self.path / self.INDEX

    @property
    def failures_path(self) -> Path:
        return self.path / self.FAILURES

    @property
    def manifest_path(self) -> Path:
        return self.path / self.MANIFEST

    @property
    def build_path(self) -> Path:
        return self.path / self.BUILD

    @property
    def qa_dir(self) -> Path:
        return self.path / "qa"

    @property
    def objects_dir(self) -> Path:
        return self.path / "objects"

    def partial_dir(self, shard: str | None = None) -> Path:
        """The staging folder of unfinished shards (of `shard`, when given)."""
        base = self.path / self.PARTIAL
        return base if shard is None else base / shard

    def logs_dir(self) -> Path:
        return self.path / self.LOGS

    def shard_path(self, name: str) -> Path:
        return self.path / name

    # -- the one writer ---------------------------------------------------------------
    @contextmanager
    def lock(self) -> Iterator["BuildFolder"]:
        """Hold the folder for one build: an exclusive flock on ``.lock``, which the
        kernel releases when the process ends however it ends. A second build of the
        folder is refused with FolderBusy naming the holder's process id."""
        path = self.path / self.LOCK
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = os.pread(fd, 32, 0).decode(errors="replace").strip() or "?"
                raise FolderBusy(f"{self.path} is being built by process {holder}") from None
            os.ftruncate(fd, 0)
            os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
            yield self
        finally:
            os.close(fd)                 # closing the descriptor drops the lock

    def clean_temporaries(self) -> int:
        """Remove the hidden temporary files that writers killed mid-write left behind
        (``.NAME.tmp-PID``), here and in the staging folders; call it holding the lock.
        Returns how many were removed."""
        removed = 0
        for folder in [self.path, *sorted(self.partial_dir().glob("*"))]:
            for tmp in folder.glob(".*.tmp*"):
                if tmp.is_file():
                    tmp.unlink()
                    removed += 1
        return removed

    # -- reading ----------------------------------------------------------------------
    def is_build(self) -> bool:
        return self.index_path.is_file()

    def require(self) -> "BuildFolder":
        """This folder, or a DataError when it holds no build."""
        if not self.is_build():
            raise DataError(f"{self.path}: no {self.INDEX} (not a build folder?)")
        return self

    def index(self, split: str | None = None) -> list[dict]:
        """Index entries (of `split`), in file order."""
        return [e for e in read_jsonl(self.index_path)
                if split is None or e["split"] == split]

    def failures(self) -> list[dict]:
        return read_jsonl(self.failures_path)

    def manifest(self) -> dict:
        if not self.manifest_path.is_file():
            raise DataError(f"{self.path}: no {self.MANIFEST} (not a build folder?)")
        return json.loads(self.manifest_path.read_text())

    def shards(self, split: str | None = None) -> list[str]:
        """Names of the shards holding indexed samples (of `split`), sorted; a DataError
        when there are none."""
        names = sorted({e["shard"] for e in self.require().index(split)})
        if not names:
            raise DataError(f"{self.path}: no samples"
                            + (f" in split '{split}'" if split else ""))
        return names

    def samples(self, split: str | None = None) -> Iterator[tuple[str, dict[str, bytes]]]:
        """(key, members) of every sample of the shards of `split` (or all), in order."""
        for shard in self.shards(split):
            yield from read_tar(self.shard_path(shard)).items()

    def entry(self, key: str) -> dict:
        entry = next((e for e in self.require().index() if e["key"] == key), None)
        if entry is None:
            raise DataError(f"{self.path}: no sample '{key}' (see {self.INDEX})")
        return entry

    def sample(self, key: str) -> tuple[dict, dict[str, bytes]]:
        """(meta, members) of one sample, read from its shard."""
        shard = self.shard_path(self.entry(key)["shard"])
        for _, meta, members in iter_shard(str(shard), lambda k, m: k == key):
            return meta, members
        raise DataError(f"{shard}: sample '{key}' is missing")
