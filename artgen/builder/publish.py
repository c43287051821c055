"""A build published at a URL (object storage, `artgen.storage`), with no folder shared
between the machines that make it.

The driver keeps a local working copy of the build folder (`storage.cache_folder`):
its bookkeeping is pulled from the URL when a build starts (the URL is the truth) and
published there as it changes; procedural objects are uploaded once, so that workers
on other machines fetch what they render. Workers stage variants in their own local
folder and upload each finished shard in one piece (a retried shard replaces its
object: never a second copy), then drop their local copy. One build holds the URL at a
time: a lease object (`.lock`) it creates exclusively and renews; a lease not renewed
for `LEASE_S` is a crashed build's, and a new build takes it over.
"""
from __future__ import annotations

import json
import logging
import os
import shutil
import socket
import threading
import time
import uuid
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

from artgen.errors import FolderBusy
from artgen.shards.folder import BuildFolder
from artgen.storage import Remote

log = logging.getLogger(__name__)
LEASE_S = 120.0          # a lease older than this is a crashed build's
RENEW_S = 20.0           # how often a running build renews its lease
#: the bookkeeping a build keeps at its URL, beside the shards
BOOKKEEPING = (BuildFolder.BUILD, BuildFolder.INDEX, BuildFolder.FAILURES,
               BuildFolder.MANIFEST, BuildFolder.CARD)


@contextmanager
def leased(remote: Remote) -> Iterator[None]:
    """Hold the URL for this build: a FolderBusy naming the holder when another build
    renewed its lease within `LEASE_S`."""
    me = {"owner": uuid.uuid4().hex, "host": socket.gethostname(), "pid": os.getpid()}

    def lease() -> bytes:
        return json.dumps({**me, "renewed": time.time()}).encode()
    if not remote.create(BuildFolder.LOCK, lease()):
        held = remote.read_bytes(BuildFolder.LOCK) or b"{}"
        try:
            holder = json.loads(held)
            age = time.time() - float(holder.get("renewed", 0))
        except (ValueError, TypeError, AttributeError):
            holder, age = {}, LEASE_S + 1           # unreadable: no build renews it
        if age < LEASE_S:
            raise FolderBusy(f"{remote.url} is being built by process {holder.get('pid', '?')}"
                             f" on {holder.get('host', '?')} (lease renewed {age:.0f} s ago)")
        log.warning("%s: taking over the lease of a build that stopped renewing it %.0f s "
                    "ago (process %s on %s)", remote.url, age, holder.get("pid", "?"),
                    holder.get("host", "?"))
        remote.delete(BuildFolder.LOCK)
        if not remote.create(BuildFolder.LOCK, lease()):
            raise FolderBusy(f"{remote.url}: another build took the lease first")
    stop = threading.Event()

    def renew():
        while not stop.wait(RENEW_S):
            try:
                remote.write_bytes(BuildFolder.LOCK, lease())
            except Exception as exc:  # noqa: BLE001 - said, and the build goes on
                log.warning("%s: the lease was not renewed: %s", remote.url, exc)
    thread = threading.Thread(target=renew, daemon=True, name="artgen-lease")
    thread.start()
    try:
        yield
    finally:
        stop.set()
        thread.join()
        remote.delete(BuildFolder.LOCK)


def pull(remote: Remote, folder: BuildFolder) -> None:
    """Make the working copy's bookkeeping the URL's (what the URL lacks, the copy
    loses: a copy never outlives its build). A URL that holds no build empties the copy
    (its lock aside): variants staged for a build since deleted are not reused."""
    folder.path.mkdir(parents=True, exist_ok=True)
    if remote.read_bytes(BuildFolder.BUILD) is None:
        for entry in folder.path.iterdir():
            if entry.name == BuildFolder.LOCK:
                continue
            if entry.is_dir() and not entry.is_symlink():
                shutil.rmtree(entry)
            else:
                entry.unlink()
    for name in BOOKKEEPING:
        if not remote.get(name, folder.path / name):
            (folder.path / name).unlink(missing_ok=True)


def publish(remote: Remote, folder: BuildFolder, names=BOOKKEEPING) -> None:
    """Upload the working copy's bookkeeping files `names` (those it has)."""
    for name in names:
        path = folder.path / name
        if path.is_file():
            remote.put(path, name)


def publish_objects(remote: Remote, folder: BuildFolder) -> int:
    """Upload the generated objects (``objects/``) the URL lacks or holds at another
    size; how many files went up."""
    base = folder.objects_dir
    if not base.is_dir():
        return 0
    there = {f"objects/{k}": v for k, v in remote.tree_sizes("objects").items()}
    sent = 0
    for path in sorted(p for p in base.rglob("*") if p.is_file()):
        name = path.relative_to(folder.path).as_posix()
        if there.get(name) != path.stat().st_size:
            remote.put(path, name)
            sent += 1
    return sent


def fetch_object(remote: Remote, folder: BuildFolder, name: str) -> Path:
    """The object folder `name` in this worker's working copy, downloaded from the URL
    when the copy lacks it (into a temporary folder renamed when whole, so a worker
    lost mid-download leaves nothing a later one takes for the object)."""
    local = folder.objects_dir / name
    if not local.is_dir():
        partial = folder.objects_dir / f".{name}.tmp-{os.getpid()}"
        shutil.rmtree(partial, ignore_errors=True)
        for rel in sorted(remote.tree_sizes(f"objects/{name}")):
            remote.get(f"objects/{name}/{rel}", partial / rel)
        try:
            partial.rename(local)
        except OSError:              # another worker of this node fetched it first
            shutil.rmtree(partial, ignore_errors=True)
    return local


def publish_shard(remote: Remote, folder: BuildFolder, shard: str) -> int:
    """Upload a finished shard in one piece and drop the local copy; its bytes."""
    path = folder.shard_path(shard)
    size = path.stat().st_size
    remote.put(path, shard)
    path.unlink()
    return size
