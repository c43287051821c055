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
import logging
import os
import re
from contextlib import contextmanager
from dataclasses import MISSING, asdict, dataclass, field, fields
from pathlib import Path
from typing import Iterator

from artgen.errors import DataError, FolderBusy
from artgen.contract import is_shard_name
from artgen.files import open_own, parse_json, read_jsonl, write_json
from artgen.shards.tar import iter_shard, read_tar, write_tar

log = logging.getLogger(__name__)

SPLITS = ("train", "val", "test", "heldout")
INDEX_NAME = "index.jsonl"


_KINDS = {"str": str, "int": int, "bool": bool, "dict": dict, "list": list}


def _typed(cls, record, where: str):
    """`cls` from a JSON record's fields (extra fields are ignored: a newer writer);
    a DataError naming `where` and the fields when one is missing or of another kind,
    or the record is not an object."""
    if not isinstance(record, dict):
        raise DataError(f"{where}: expected a JSON object, got {type(record).__name__}")
    what = f"not an artgen {cls.__name__} record"
    missing = [f.name for f in fields(cls) if f.name not in record
               and f.default is MISSING and f.default_factory is MISSING]
    if missing:
        raise DataError(f"{where}: {what} (it lacks {', '.join(missing)})")
    for f in fields(cls):
        kind = _KINDS.get(str(f.type))
        value = record.get(f.name)
        if f.name in record and kind and (not isinstance(value, kind) or
                                          (kind is int and isinstance(value, bool))):
            raise DataError(f"{where}: {what} ('{f.name}' is a {type(value).__name__}, "
                            f"not a {kind.__name__})")
    return cls(**{f.name: record[f.name] for f in fields(cls) if f.name in record})


@dataclass(frozen=True, kw_only=True)
class IndexEntry:
    """One line of ``index.jsonl``: a finished sample and where it is stored."""

    key: str
    shard: str
    split: str
    object: str
    joint: str
    index: int            # the variant's number (the key's last part)
    views: int
    sha256: str           # of the sample's members (`artgen.shards.tar.sample_sha256`)

    @classmethod
    def parse(cls, record, where: str = INDEX_NAME) -> "IndexEntry":
        return _typed(cls, record, where)

    def record(self) -> dict:
        return asdict(self)


@dataclass(frozen=True, kw_only=True)
class FailureRecord:
    """One line of ``failures.jsonl``: a variant (or an object) that made no sample,
    the stage it failed at and why; ``retry``: the machine's trouble (a worker or a
    helper lost), which a rerun tries again."""

    key: str
    object: str
    joint: str
    shard: str
    stage: str            # load | augment | plan | render | encode
    error: str            # the first line
    detail: str = ""      # the message's last 2000 characters
    traceback_tail: str = ""
    stderr_tail: str = ""
    retry: bool = False

    @classmethod
    def of(cls, *, key: str, object: str, joint: str, shard: str, stage: str,
           error: BaseException | str, trace: str = "", stderr: str = "",
           retry: bool = False) -> "FailureRecord":
        """The record of `error` (its first line, its last 2000 characters) and the
        tails of its traceback and of the worker's stderr."""
        text = str(error)
        return cls(key=key, object=object, joint=joint, shard=shard, stage=stage,
                   error=text.splitlines()[0] if text else repr(error), detail=text[-2000:],
                   traceback_tail=trace[-2000:], stderr_tail=stderr[-2000:], retry=retry)

    @classmethod
    def parse(cls, record, where: str = "failures.jsonl") -> "FailureRecord":
        return _typed(cls, record, where)

    @classmethod
    def checked(cls, record, where: str) -> dict:
        """A failure log's line as a record's dict, once it parses as one."""
        return cls.parse(record, where).record()

    def record(self) -> dict:
        return asdict(self)


@dataclass(kw_only=True)
class Manifest:
    """``manifest.json``: what a build holds and whether it is complete."""

    schema_version: int
    artgen: str
    recipe: str
    seed: int
    views_per_sample: int
    samples: int
    failures: int
    planned: int
    missing: int
    complete: bool
    splits: dict = field(default_factory=dict)     # split -> samples, objects
    shards: dict = field(default_factory=dict)     # name -> split, samples, bytes
    objects: list = field(default_factory=list)    # name, category, split, joints, error

    @classmethod
    def parse(cls, record, where: str = "manifest") -> "Manifest":
        return _typed(cls, record, where)

    def record(self) -> dict:
        return asdict(self)


def standing_failures(records: list[dict], indexed) -> dict[str, dict]:
    """Key -> the failure that stands for it: its last record in failures.jsonl (a
    rerun that tries a variant again appends a new one if it fails again), unless
    the key is indexed since (the retry made it)."""
    out: dict[str, dict] = {}
    for r in records:
        if r["key"] not in indexed:
            out.pop(r["key"], None)            # the last record counts, in file order
            out[r["key"]] = r
    return out


class BuildFolder:
    BUILD = "build.json"
    MANIFEST = "manifest.json"
    INDEX = INDEX_NAME
    CARD = "README.md"            # the dataset card (artgen.shards.card)
    FAILURES = "failures.jsonl"
    PARTIAL = ".partial"
    FAILED = ".failed.json"       # a failed variant's record, beside the staged ones
    LOGS = ".logs"
    LOCK = ".lock"
    bytes_read = 0                # downloaded to read it (a build at a URL counts them)

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self._by_key: tuple = (None, {})     # (the index file's stamp, key -> entry)

    def __repr__(self) -> str:
        return f"BuildFolder({str(self.path)!r})"

    @property
    def where(self) -> str:
        """The build as messages name it."""
        return str(self.path)

    def where_of(self, name: str) -> str:
        """A file of the build as messages name it (at a URL: its URL, not the copy)."""
        return f"{self.where}/{name}"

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

    def staged_path(self, shard: str, key: str) -> Path:
        """Where a finished sample of an unfinished shard waits (a one-sample tar)."""
        return self.partial_dir(shard) / f"{key}.tar"

    def views_path(self, shard: str, key: str) -> Path:
        """Where a staged sample's view count waits beside its tar (the index's
        `views`, so finishing the shard parses no meta.json)."""
        return self.partial_dir(shard) / f"{key}.views.json"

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

    def failed_path(self, shard: str, key: str) -> Path:
        """Where a failed variant of an unfinished shard is recorded."""
        return self.partial_dir(shard) / f"{key}{self.FAILED}"

    def failed_records(self, shard: str) -> dict[str, bytes]:
        """Key -> the failure record (its bytes) of each recorded variant of an
        unfinished shard."""
        partial = self.partial_dir(shard)
        if not partial.is_dir():
            return {}
        return {p.name.removesuffix(self.FAILED): p.read_bytes()
                for p in sorted(partial.glob(f"*{self.FAILED}"))}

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

    #: the names artgen writes atomically in a build folder (their temporaries are its own)
    WRITTEN = re.compile(r"(build\.json|manifest\.json|README\.md|.+\.tar"
                         r"|.+\.(failed|views)\.json)")

    def is_temporary(self, name: str) -> bool:
        """Whether `name` is the temporary of a file artgen writes here
        (``.manifest.json.tmp-123``): a user's ``.notes.tmp-1`` is not."""
        m = re.fullmatch(r"\.(.+)\.tmp-\d+", name)
        return bool(m and self.WRITTEN.fullmatch(m.group(1)))

    #: the names a build writes in its folder (a user's file of such a name would be lost)
    OWN = frozenset({BUILD, MANIFEST, INDEX, FAILURES, PARTIAL, LOGS, LOCK, "objects", "qa"})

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

    # -- reading ----------------------------------------------------------------------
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

    def failures(self) -> list[dict]:
        """The failures that stand (see :func:`standing_failures`), in file order."""
        keys = {e.key for e in self.index()} if self.index_path.is_file() else set()
        return list(standing_failures(read_jsonl(
            self.failures_path, where=self.where_of(self.FAILURES),
            parse=FailureRecord.checked), keys).values())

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


class RemoteBuild(BuildFolder):
    """A build at a storage URL, read as a build folder: its bookkeeping (manifest,
    index, failures, card) downloaded once into a local copy, its shards streamed from
    the URL (`shard_path` is the shard's URL); `bytes_read` counts what was fetched."""

    def __init__(self, url: str):
        from artgen.storage import Remote, cache_folder
        self.remote = Remote(url)
        super().__init__(cache_folder(self.remote.url, "read"))
        self.path.mkdir(parents=True, exist_ok=True)
        self.bytes_read = 0
        for name in (self.BUILD, self.INDEX, self.FAILURES, self.MANIFEST):
            local = self.path / name    # written whole: DDP ranks of a machine share it
            if self.remote.get(name, local):
                self.bytes_read += local.stat().st_size
            else:
                local.unlink(missing_ok=True)

    def __repr__(self) -> str:
        return f"RemoteBuild({self.remote.url!r})"

    @property
    def where(self) -> str:
        return self.remote.shown

    def shard_path(self, name: str) -> str:                   # type: ignore[override]
        return self.remote.uri(name)

    def read_shard(self, name: str) -> dict[str, dict[str, bytes]]:
        """Every sample of shard `name`, streamed from the URL (a missing shard is a
        FileNotFoundError, as a local one is)."""
        with self.remote.fs.open(self.remote.path(name), "rb") as stream:
            samples = read_tar(self.shard_path(name), stream)
            self.bytes_read += stream.tell()
        return samples

    def shard_files(self) -> dict[str, int]:
        return {n: b for n, b in self.remote.sizes().items() if is_shard_name(n)}


def open_build(source: str | Path) -> BuildFolder:
    """The build at `source`: a local folder, or a storage URL (`RemoteBuild`)."""
    from artgen.storage import is_url, local_path
    return RemoteBuild(str(source)) if is_url(source) else BuildFolder(local_path(source))


def names_a_build(source) -> bool:
    """Whether `source` names a build (a folder, or a storage URL that is not a
    shard's) rather than shards."""
    from artgen.storage import is_url, local_path
    if not isinstance(source, (str, Path)):
        return False
    if is_url(source):
        return not is_shard_name(str(source).rstrip("/").rsplit("/", 1)[-1])
    return local_path(source).is_dir()
