"""A build published at a URL (object storage, `artgen.storage`), with no folder shared
between the machines that make it.

The driver keeps a local working copy of the build folder (`Store.cache`):
its bookkeeping is pulled from the URL when a build starts (the URL is the truth) and
published there as it changes; procedural objects are uploaded once, so that workers
on other machines fetch what they render. Workers stage variants in their own local
folder and upload each finished shard in one piece (a retried shard replaces its
object: never a second copy), then drop their local copy. One build holds the URL at a
time (`artgen.builder.lease`).
"""
from __future__ import annotations

import os
import shutil
from pathlib import Path

from artgen.shards.staging import Staging
from artgen.storage import Store

#: the bookkeeping a build keeps at its URL, beside the shards
BOOKKEEPING = (Staging.BUILD, Staging.INDEX, Staging.FAILURES,
               Staging.MANIFEST, Staging.CARD)


def pull(store: Store, folder: Staging) -> None:
    """Make the working copy's bookkeeping the URL's (what the URL lacks, the copy
    loses: a copy never outlives its build). A URL that holds no build (no build.json)
    empties the copy (its lock aside) and gives it nothing: variants staged for a build
    since deleted are not reused, and files of a build's names there are not its."""
    folder.path.mkdir(parents=True, exist_ok=True)
    built = store.read_bytes(Staging.BUILD) is not None
    if not built:
        for entry in folder.path.iterdir():
            if entry.name == Staging.LOCK:
                continue
            if entry.is_dir() and not entry.is_symlink():
                shutil.rmtree(entry)
            else:
                entry.unlink()
        return
    for name in BOOKKEEPING:
        if not store.get(name, folder.path / name):
            (folder.path / name).unlink(missing_ok=True)


def publish(store: Store, folder: Staging, names=BOOKKEEPING) -> None:
    """Upload the working copy's bookkeeping files `names` (those it has)."""
    for name in names:
        path = folder.path / name
        if path.is_file():
            store.put(path, name)


def publish_objects(store: Store, folder: Staging) -> int:
    """Upload the generated objects (``objects/``) the URL lacks or holds at another
    size; how many files went up."""
    base = folder.objects_dir
    if not base.is_dir():
        return 0
    there = {f"objects/{k}": v for k, v in store.tree_sizes("objects").items()}
    sent = 0
    for path in sorted(p for p in base.rglob("*") if p.is_file()):
        name = path.relative_to(folder.path).as_posix()
        if there.get(name) != path.stat().st_size:
            store.put(path, name)
            sent += 1
    return sent


def fetch_object(store: Store, folder: Staging, name: str) -> Path:
    """The object folder `name` in this worker's working copy, downloaded from the URL
    when the copy lacks it (into a temporary folder renamed when whole, so a worker
    lost mid-download leaves nothing a later one takes for the object)."""
    local = folder.objects_dir / name
    if not local.is_dir():
        partial = folder.objects_dir / f".{name}.tmp-{os.getpid()}"
        shutil.rmtree(partial, ignore_errors=True)
        for rel in sorted(store.tree_sizes(f"objects/{name}")):
            store.get(f"objects/{name}/{rel}", partial / rel)
        try:
            partial.rename(local)
        except OSError:              # another worker of this node fetched it first
            shutil.rmtree(partial, ignore_errors=True)
    return local


def publish_shard(store: Store, folder: Staging, shard: str) -> int:
    """Upload a finished shard in one piece and drop the local copy; its bytes."""
    path = folder.shard_path(shard)
    size = path.stat().st_size
    store.put(path, shard)
    path.unlink()
    return size
