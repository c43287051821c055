"""Reading a build folder (`artgen.shards.layout`): its index, failures, manifest and
samples, at a local path (`BuildFolder`) or at a storage URL (`UrlBuild`, the twin of
the builder's `UrlTarget`); `open_build` gives either. The index is the single truth of
what exists. Readers never modify the folder (a torn last log line is skipped, not cut
off).
"""
from __future__ import annotations

import logging
from pathlib import Path
from typing import Iterator

from artgen.contract import is_shard_name
from artgen.errors import DataError
from artgen.files import parse_json, read_jsonl
from artgen.shards.layout import BuildLayout
from artgen.shards.records import FailureRecord, IndexEntry, Manifest, standing_failures
from artgen.shards.tar import iter_shard, read_tar
from artgen.storage import Store, locate

log = logging.getLogger(__name__)


class BuildFolder(BuildLayout):
    """A build folder at `path`, read."""

    bytes_read = 0                # downloaded to read it (a build at a URL counts them)

    def __init__(self, path: str | Path):
        super().__init__(path)
        self._by_key: tuple = (None, {})     # (the index file's stamp, key -> entry)

    def is_build(self) -> bool:
        return self.index_path.is_file()

    def require(self) -> "BuildFolder":
        """This folder, or a DataError when it holds no build."""
        if not self.is_build():
            raise DataError(f"{self.where}: no {self.INDEX} (not a build folder?)")
        return self

    def index(self, split: str | None = None) -> list[IndexEntry]:
        """Index entries (of `split`), in file order."""
        entries = read_jsonl(self.index_path, where=self.where_of(self.INDEX),
                             parse=IndexEntry.parse)
        return [e for e in entries if split is None or e.split == split]

    def failures(self) -> list[FailureRecord]:
        """The failures that stand (see :func:`standing_failures`), in file order."""
        keys = {e.key for e in self.index()} if self.index_path.is_file() else set()
        return list(standing_failures(read_jsonl(
            self.failures_path, where=self.where_of(self.FAILURES),
            parse=FailureRecord.parse), keys).values())

    def manifest(self) -> Manifest:
        if not self.manifest_path.is_file():
            raise DataError(f"{self.where}: no {self.MANIFEST} (not a build folder?)")
        where = self.where_of(self.MANIFEST)
        return Manifest.parse(parse_json(self.manifest_path.read_bytes(), where), where)

    def shards(self, split: str | None = None) -> list[str]:
        """Names of the shards holding indexed samples (of `split`), sorted; a DataError
        when there are none."""
        return list(self.shard_counts(split))

    def shard_counts(self, split: str | None = None, keys: set[str] | None = None
                     ) -> dict[str, int]:
        """Shard name -> its indexed samples (of `split`; of those, the ones in `keys`),
        sorted by name, from one reading of the index; a DataError when the split has
        no samples."""
        return self.indexed(split, keys)[0]

    def indexed(self, split: str | None = None, keys: set[str] | None = None
                ) -> tuple[dict[str, int], set[str]]:
        """(`shard_counts`, the keys they count): what a reader of the split reads,
        and nothing a shard holds that the index does not name."""
        entries = self.require().index(split)
        if not entries:
            raise DataError(f"{self.where}: no samples"
                            + (f" in split '{split}'" if split else ""))
        counts = dict.fromkeys(sorted({e.shard for e in entries}), 0)
        for e in entries:
            counts[e.shard] += keys is None or e.key in keys
        if keys is not None:
            missing = sorted(set(keys) - {e.key for e in entries})
            if len(missing) == len(keys):
                raise DataError(f"{self.where}: none of the {len(keys)} keys asked for is in "
                                f"split '{split}' (e.g. '{missing[0]}')")
            if missing:
                log.warning("%s: %d of the %d keys asked for are not in split '%s' (e.g. "
                            "'%s')", self.where, len(missing), len(keys), split, missing[0])
        return counts, {e.key for e in entries if keys is None or e.key in keys}

    def samples(self, split: str | None = None) -> Iterator[tuple[str, dict[str, bytes]]]:
        """(key, members) of every sample of the shards of `split` (or all), in order."""
        for shard in self.shards(split):
            yield from self.read_shard(shard).items()

    def read_shard(self, name: str) -> dict[str, dict[str, bytes]]:
        """Every sample of shard `name` (`artgen.shards.tar.read_tar`)."""
        return read_tar(self.shard_path(name))

    def shard_files(self) -> dict[str, int]:
        """Name -> bytes of the shard files the build holds (indexed or not)."""
        return {p.name: p.stat().st_size for p in self.path.glob("*.tar")
                if is_shard_name(p.name) and p.is_file()}

    def entry(self, key: str) -> IndexEntry:
        """The index entry of `key`; the index is read once while it is unchanged (a
        viewer or an export asks for many keys)."""
        stat = self.require().index_path.stat()
        stamp = (stat.st_mtime_ns, stat.st_size, stat.st_ino)
        if self._by_key[0] != stamp:
            entries: dict[str, IndexEntry] = {}
            for e in self.index():
                entries.setdefault(e.key, e)         # the first line of a key, as before
            self._by_key = (stamp, entries)
        entry = self._by_key[1].get(key)
        if entry is None:
            raise DataError(f"{self.where}: no sample '{key}' (see {self.INDEX})")
        return entry

    def sample(self, key: str) -> tuple[dict, dict[str, bytes]]:
        """(meta, members) of one sample, read from its shard."""
        shard = self.shard_path(self.entry(key).shard)
        for _, meta, members in iter_shard(str(shard), lambda k, m: k == key):
            return meta, members
        raise DataError(f"{shard}: sample '{key}' is missing")


class UrlBuild(BuildFolder):
    """A build at a storage URL, read as a build folder: its bookkeeping (manifest,
    index, failures, card) downloaded once into a local copy, its shards streamed from
    the URL (`shard_path` is the shard's URL); `bytes_read` counts what was fetched."""

    def __init__(self, store: "Store"):
        self.store = store
        super().__init__(store.cache("read"))
        self.path.mkdir(parents=True, exist_ok=True)
        self.bytes_read = 0
        for name in (self.BUILD, self.INDEX, self.FAILURES, self.MANIFEST):
            local = self.path / name    # written whole: DDP ranks of a machine share it
            if self.store.get(name, local):
                self.bytes_read += local.stat().st_size
            else:
                local.unlink(missing_ok=True)

    def __repr__(self) -> str:
        return f"UrlBuild({self.store.url!r})"

    @property
    def where(self) -> str:
        return self.store.shown

    def shard_path(self, name: str) -> str:                   # type: ignore[override]
        return self.store.uri(name)

    def read_shard(self, name: str) -> dict[str, dict[str, bytes]]:
        """Every sample of shard `name`, streamed from the URL (a missing shard is a
        FileNotFoundError, as a local one is)."""
        with self.store.fs.open(self.store.path(name), "rb") as stream:
            samples = read_tar(self.shard_path(name), stream)
            self.bytes_read += stream.tell()
        return samples

    def shard_files(self) -> dict[str, int]:
        return {n: b for n, b in self.store.sizes().items() if is_shard_name(n)}


def open_build(source: str | Path) -> BuildFolder:
    """The build at `source`: a local folder, or a storage URL (`UrlBuild`)."""
    where = locate(source)
    return UrlBuild(where) if isinstance(where, Store) else BuildFolder(where)


def names_a_build(source) -> bool:
    """Whether `source` names a build (a folder, or a storage URL that is not a
    shard's) rather than shards."""
    if not isinstance(source, (str, Path)):
        return False
    where = locate(source)
    if isinstance(where, Store):
        return not is_shard_name(where.url.rsplit("/", 1)[-1])
    return where.is_dir()
