"""A build folder's layout, the one place that knows it::

    build.json        the recipe this folder is built from (a rerun must match it)
    manifest.json     summary: counts per split, shards, objects and their splits
    index.jsonl       one line per finished sample: key, shard, split, sha256, ...
    failures.jsonl    one line per failed variant or object: stage, error, tails
    README.md         the dataset card (artgen.shards.card), unless a user's own
    {split}-{i:06d}.tar
    objects/          generated procedural objects (procedural recipes)
    qa/               QA reports (artgen qa, build --qa)
    .partial/ .logs/  staging of unfinished shards, worker logs
    .maps/            objects' visibility maps, surveyed once for all workers
    .lock             held by the one build writing the folder

`BuildLayout` names these paths; `artgen.shards.staging` writes a folder (the build
driver and its workers alone), `artgen.shards.folder` reads one.
"""
from __future__ import annotations

import re
from pathlib import Path


class BuildLayout:
    """The paths of the build folder at `path`."""

    BUILD = "build.json"
    MANIFEST = "manifest.json"
    INDEX = "index.jsonl"
    CARD = "README.md"
    FAILURES = "failures.jsonl"
    PARTIAL = ".partial"
    FAILED = ".failed.json"       # a failed variant's record, beside the staged ones
    LOGS = ".logs"
    MAPS = ".maps"
    LOCK = ".lock"

    #: the names a build writes in its folder (a user's file of such a name would be lost)
    OWN = frozenset({BUILD, MANIFEST, INDEX, FAILURES, PARTIAL, LOGS, MAPS, LOCK, "objects",
                     "qa"})

    #: the names artgen writes atomically in a build folder (their temporaries are its own)
    WRITTEN = re.compile(r"(build\.json|manifest\.json|README\.md|.+\.tar"
                         r"|.+\.(failed|views)\.json)")

    def __init__(self, path: str | Path):
        self.path = Path(path)

    def __repr__(self) -> str:
        return f"{type(self).__name__}({str(self.path)!r})"

    @property
    def where(self) -> str:
        """The build as messages name it."""
        return str(self.path)

    def where_of(self, name: str) -> str:
        """A file of the build as messages name it (at a URL: its URL, not the copy)."""
        return f"{self.where}/{name}"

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

    def logs_dir(self) -> Path:
        return self.path / self.LOGS

    def shard_path(self, name: str) -> Path:
        return self.path / name

    @property
    def maps_dir(self) -> Path:
        """Where a build's processes keep the visibility maps they surveyed."""
        return self.path / self.MAPS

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

    def failed_path(self, shard: str, key: str) -> Path:
        """Where a failed variant of an unfinished shard is recorded."""
        return self.partial_dir(shard) / f"{key}{self.FAILED}"

    def is_temporary(self, name: str) -> bool:
        """Whether `name` is the temporary of a file artgen writes here
        (``.manifest.json.tmp-123``): a user's ``.notes.tmp-1`` is not."""
        m = re.fullmatch(r"\.(.+)\.tmp-\d+", name)
        return bool(m and self.WRITTEN.fullmatch(m.group(1)))
