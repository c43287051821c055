"""Where a build writes: `open_target(out)` is a `FolderTarget` (a local build folder)
or a `UrlTarget` (a local working copy of the folder plus the store at the URL,
published with `artgen.builder.publish`), with the same verbs, so that the driver
(`artgen.builder.run`), the shard workers and the executors never ask which.

The driver's verbs: `begin` (check, hold, pull), `publish`, `publish_objects`,
`check_held`, `shard_file`, `shard_sizes`. The workers' verbs: `for_node`,
`object_folder`, `fetch_shard`, `ship`, `node_probe`/`node_sees`. Where the target is
a folder, the verbs that publish or fetch do nothing: the folder is the build. A
target is handed to worker processes and Ray actors as it is (pickled without its
lease: a worker checks the lease by its owner's name).
"""
from __future__ import annotations

import time
import uuid
from contextlib import contextmanager
from pathlib import Path
from typing import Callable, Iterator

from artgen.builder.jobs import Job
from artgen.contract import is_shard_name
from artgen.errors import BuildError
from artgen.shards.staging import Staging
from artgen.storage import Store, locate

#: seconds between two uploads of a URL build's index and failure log
PUBLISH_EVERY_S = 10.0

#: what `begin` calls with the entries of a target that holds no build.json
Refuse = Callable[[list[str]], None]


def open_target(out: str | Path) -> "FolderTarget | UrlTarget":
    """The target a build at `out` (a folder, a ``file://`` or a storage URL) writes."""
    where = locate(out)
    return UrlTarget(where) if isinstance(where, Store) else FolderTarget(where)


class FolderTarget:
    """A build in a local folder: the folder is the build, seen by every worker."""

    def __init__(self, path: Path):
        self.folder = Staging(path)
        self.where = str(path)          # the build as messages name it

    # -- the driver ---------------------------------------------------------------------
    @contextmanager
    def begin(self, refuse_unowned: Refuse) -> Iterator[None]:
        """Hold the build while the block runs: the folder checked (`refuse_unowned`
        sees its entries when it holds no build.json), locked, cleared of temporaries."""
        out = self.folder.path
        if out.exists() and not out.is_dir():
            raise BuildError(f"{out} exists and is not a folder")
        if out.is_dir() and not self.folder.build_path.exists():
            refuse_unowned([p.name for p in out.iterdir()])
        out.mkdir(parents=True, exist_ok=True)
        with self.folder.lock():
            self.folder.clean_temporaries()
            yield

    def publish(self, names: tuple[str, ...] | None = None, now: bool = True) -> None:
        """Make the bookkeeping files `names` (all, by default) the build's."""

    def publish_objects(self) -> None:
        """Make the generated objects the build's (where workers read them)."""

    def check_held(self) -> None:
        """Between the executor's steps: raise once this build no longer holds its
        target."""

    @contextmanager
    def shard_file(self, shard: str) -> Iterator[Path]:
        """A finished shard as a local file while the block runs."""
        yield self.folder.shard_path(shard)

    def shard_sizes(self) -> dict[str, int]:
        """Shard name -> bytes of the shards written."""
        return {p.name: p.stat().st_size for p in self.folder.path.iterdir()
                if is_shard_name(p.name) and p.is_file()}

    # -- the workers --------------------------------------------------------------------
    def for_node(self, node: str) -> "FolderTarget":
        """The target a worker on Ray node `node` writes: the folder every node mounts."""
        return self

    def object_folder(self, job: Job) -> str:
        """Where a worker reads `job`'s object."""
        return job.folder

    def fetch_shard(self, shard: str) -> None:
        """Bring a written shard that a retry rewrites into the worker's folder."""

    def ship(self, shard: str) -> None:
        """Make a shard the worker finished the build's."""

    def node_probe(self) -> str | None:
        """Before Ray workers start: what each must find (a file written into the
        folder, which a node that does not mount it cannot see)."""
        token = self.folder.partial_dir() / f"node-check-{uuid.uuid4().hex}"
        token.parent.mkdir(parents=True, exist_ok=True)
        token.write_bytes(b"")
        return str(token)

    def node_sees(self, probe: str | None) -> str | None:
        """On a worker's node: None when it can write the build, else why not."""
        if probe is not None and Path(probe).is_file():
            return None
        return ("does not see the output folder; every node writes its shards there, so "
                "it must be on a filesystem all nodes mount at the same path")

    def end_probe(self, probe: str | None) -> None:
        if probe is not None:
            Path(probe).unlink(missing_ok=True)


class UrlTarget(FolderTarget):
    """A build at a storage URL: a local working copy (its cache folder) pulled from
    the store when the build begins, published as it goes, under the build's lease
    (`artgen.builder.lease`); workers stage in a copy of their own and upload shards."""

    def __init__(self, store: Store, folder: Path | None = None, owner: str | None = None):
        self.store = store
        self.folder = Staging(folder or store.cache())
        self.where = store.shown
        self.owner = owner              # whose lease the workers check before uploading
        self.lease = None               # the driver's lease while the build runs
        self._published = 0.0

    def __getstate__(self) -> dict:
        return {**self.__dict__, "lease": None}

    @contextmanager
    def begin(self, refuse_unowned: Refuse) -> Iterator[None]:
        """Hold the build while the block runs: the store checked writable before
        anything renders (`refuse_unowned` sees the URL's entries when it holds no
        build.json), the URL leased, its bookkeeping pulled into the copy."""
        from artgen.builder.lease import Lease
        from artgen.builder.publish import pull
        self.store.check_writable()
        there = self.store.entries()
        if Staging.BUILD not in there:
            refuse_unowned(list(there))
        self.folder.path.mkdir(parents=True, exist_ok=True)
        with self.folder.lock(), Lease(self.store).held() as self.lease:
            self.owner = self.lease.owner
            pull(self.store, self.folder)
            self.folder.clean_temporaries()
            yield

    def publish(self, names: tuple[str, ...] | None = None, now: bool = True) -> None:
        """Upload the bookkeeping `names` (all, by default; `now`: else only once every
        PUBLISH_EVERY_S), once the lease is renewed: never after it was lost."""
        if not now and time.monotonic() - self._published < PUBLISH_EVERY_S:
            return
        from artgen.builder.publish import BOOKKEEPING, publish
        self.lease.renew()
        publish(self.store, self.folder, names or BOOKKEEPING)
        self._published = time.monotonic()

    def publish_objects(self) -> None:
        from artgen.builder.publish import publish_objects
        publish_objects(self.store, self.folder)

    def check_held(self) -> None:
        self.lease.check()

    @contextmanager
    def shard_file(self, shard: str) -> Iterator[Path]:
        """The shard downloaded (a worker published it and dropped its copy)."""
        path = self.folder.qa_dir / f".{shard}.{uuid.uuid4().hex[:8]}"
        self.store.get(shard, path)
        try:
            yield path
        finally:
            path.unlink(missing_ok=True)

    def shard_sizes(self) -> dict[str, int]:
        """One listing of the URL."""
        return {n: b for n, b in self.store.sizes().items() if is_shard_name(n)}

    def for_node(self, node: str) -> "UrlTarget":
        """No shared folder: each node stages in a working copy of its own."""
        return UrlTarget(self.store, self.store.cache("nodes", node[:16]), self.owner)

    def object_folder(self, job: Job) -> str:
        """A generated object from this worker's copy, fetched from the URL when the
        copy lacks it."""
        if not job.generated:
            return job.folder
        from artgen.builder.publish import fetch_object
        return str(fetch_object(self.store, self.folder, Path(job.folder).name))

    def fetch_shard(self, shard: str) -> None:
        self.store.get(shard, self.folder.shard_path(shard))

    def ship(self, shard: str) -> None:
        """Upload the shard (and drop the local copy) while the lease is the build's."""
        from artgen.builder.lease import LeaseLost, holds
        from artgen.builder.publish import publish_shard
        if not self.folder.shard_path(shard).is_file():
            return
        if not holds(self.store, self.owner):
            raise LeaseLost(f"{self.where}: this build lost its lease; {shard} is not "
                            "uploaded")
        publish_shard(self.store, self.folder, shard)

    def node_probe(self) -> None:
        return None

    def node_sees(self, probe: str | None) -> str | None:
        try:
            self.store.check_writable()
            return None
        except Exception as exc:  # noqa: BLE001 - said with the node's name
            return f"cannot write it ({exc}); every node uploads its shards there"
