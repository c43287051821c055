"""Writing a build folder (`artgen.shards.layout`): the lock of its one writer,
staged samples and failure records of unfinished shards, the temporaries a killed
writer left. Only the build driver and its workers write a folder; readers use
`artgen.shards.folder`.
"""
from __future__ import annotations

import fcntl
import os
import re
from contextlib import contextmanager
from typing import Iterator

from artgen.contract import is_shard_name
from artgen.errors import FolderBusy
from artgen.files import open_own, parse_json, write_json
from artgen.shards.layout import BuildLayout
from artgen.shards.tar import write_tar


class Staging(BuildLayout):
    """The build folder at `path`, as its writer sees it."""

    @contextmanager
    def lock(self) -> Iterator["Staging"]:
        """Hold the folder for one build: an exclusive flock on ``.lock``, which the
        kernel releases when the process ends however it ends. A second build of the
        folder is refused with FolderBusy naming the holder's process id."""
        path = self.path / self.LOCK
        fd = open_own(path, os.O_RDWR | os.O_CREAT)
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
            for tmp in folder.glob(".*.tmp-*"):
                if self.is_temporary(tmp.name) and (tmp.is_file() or tmp.is_symlink()):
                    tmp.unlink()
                    removed += 1
        return removed

    def unowned(self, names) -> tuple[list[str], list[str]]:
        """Of the entries `names` of a folder (or a URL prefix) that holds no
        ``build.json``, (those that are not artgen's, of those the ones named as a
        build's own files). Without build.json nothing there is artgen's but a lock, a
        write probe and build.json's own temporary: a user's manifest.json or index.jsonl
        is the user's, and a build would overwrite it."""
        from artgen.storage import PROBE_PREFIX
        foreign = sorted(n for n in names if n != self.LOCK and not n.startswith(PROBE_PREFIX)
                         and re.fullmatch(r"\.build\.json\.tmp-\d+", n) is None)
        return foreign, [n for n in foreign if n in self.OWN or is_shard_name(n)
                         or self.is_temporary(n)]

    def stage(self, shard: str, key: str, members: dict[str, bytes], views: int) -> None:
        """Stage a finished sample of an unfinished shard: its view count, then its
        one-sample tar (the tar, written last, is what says it is staged)."""
        write_json(self.views_path(shard, key), {"views": views}, indent=None)
        write_tar(self.staged_path(shard, key), [(key, members)])

    def staged_views(self, shard: str, key: str) -> int | None:
        """The view count of a staged sample, None when it is not staged (a tar whose
        count is missing, as an older artgen staged it, is rendered again)."""
        tar, count = self.staged_path(shard, key), self.views_path(shard, key)
        if not (tar.is_file() and count.is_file()):
            return None
        return int(parse_json(count.read_bytes(), str(count))["views"])

    def failed_records(self, shard: str) -> dict[str, bytes]:
        """Key -> the failure record (its bytes) of each recorded variant of an
        unfinished shard."""
        partial = self.partial_dir(shard)
        if not partial.is_dir():
            return {}
        return {p.name.removesuffix(self.FAILED): p.read_bytes()
                for p in sorted(partial.glob(f"*{self.FAILED}"))}
