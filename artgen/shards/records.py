"""The records of a build folder's bookkeeping, one dataclass per file: an
``index.jsonl`` line (`IndexEntry`), a ``failures.jsonl`` line (`FailureRecord`),
``manifest.json`` (`Manifest`). Each parses a JSON record with a DataError naming the
file and the field when the record is not one, and gives its JSON record back.
"""
from __future__ import annotations

from dataclasses import MISSING, asdict, dataclass, field, fields

from artgen.errors import DataError
from artgen.shards.layout import BuildLayout

SPLITS = ("train", "val", "test", "heldout")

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
    def parse(cls, record, where: str = BuildLayout.INDEX) -> "IndexEntry":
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
    cpu_seconds: float = 0.0   # the worker's CPU spent on the variant before it failed

    @classmethod
    def of(cls, *, key: str, object: str, joint: str, shard: str, stage: str,
           error: BaseException | str, trace: str = "", stderr: str = "",
           retry: bool = False, cpu_seconds: float = 0.0) -> "FailureRecord":
        """The record of `error` (its first line, its last 2000 characters) and the
        tails of its traceback and of the worker's stderr."""
        text = str(error)
        return cls(key=key, object=object, joint=joint, shard=shard, stage=stage,
                   error=text.splitlines()[0] if text else repr(error), detail=text[-2000:],
                   traceback_tail=trace[-2000:], stderr_tail=stderr[-2000:], retry=retry,
                   cpu_seconds=round(cpu_seconds, 3))

    @classmethod
    def parse(cls, record, where: str = BuildLayout.FAILURES) -> "FailureRecord":
        return _typed(cls, record, where)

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
    def parse(cls, record, where: str = BuildLayout.MANIFEST) -> "Manifest":
        return _typed(cls, record, where)

    def record(self) -> dict:
        return asdict(self)


def standing_failures(records: list[FailureRecord], indexed) -> dict[str, FailureRecord]:
    """Key -> the failure that stands for it: its last record in failures.jsonl (a
    rerun that tries a variant again appends a new one if it fails again), unless
    the key is indexed since (the retry made it)."""
    out: dict[str, FailureRecord] = {}
    for r in records:
        if r.key not in indexed:
            out.pop(r.key, None)               # the last record counts, in file order
            out[r.key] = r
    return out
