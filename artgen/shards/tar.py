"""Standard tar files in the WebDataset layout: member ``{key}.{name}`` per sample file.

Written with fixed metadata (mtime 0, uid/gid 0, mode 0644, members in a fixed order),
so the same samples always give the same bytes, and atomically: into a hidden
temporary file in the target folder, flushed to disk, then renamed.
"""
from __future__ import annotations

import hashlib
import io
import os
import tarfile
from pathlib import Path
from typing import Iterable


def sample_sha256(members: dict[str, bytes]) -> str:
    """Checksum of one sample: its member names and bytes, in sorted name order."""
    h = hashlib.sha256()
    for name in sorted(members):
        h.update(name.encode() + b"\0")
        h.update(len(members[name]).to_bytes(8, "little"))
        h.update(members[name])
    return h.hexdigest()


def write_tar(path: str | Path, samples: Iterable[tuple[str, dict[str, bytes]]]) -> Path:
    """Write `(key, members)` samples to `path` atomically; returns the path."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        with open(tmp, "wb") as f:
            with tarfile.open(fileobj=f, mode="w", format=tarfile.USTAR_FORMAT) as tar:
                for key, members in samples:
                    if "." in key:
                        raise ValueError(f"sample key '{key}' contains '.'")
                    for name in sorted(members, key=_member_order):
                        data = members[name]
                        info = tarfile.TarInfo(f"{key}.{name}")
                        info.size, info.mtime, info.mode = len(data), 0, 0o644
                        tar.addfile(info, io.BytesIO(data))
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def _member_order(name: str) -> tuple:
    """meta.json first, then views in index order, then by name."""
    return (name != "meta.json", name)


def read_tar(path: str | Path) -> dict[str, dict[str, bytes]]:
    """Samples of a tar, in file order: ``{key: {name: bytes}}``.

    Raises tarfile.ReadError (or EOFError) on a truncated or corrupt file."""
    out: dict[str, dict[str, bytes]] = {}
    with tarfile.open(path, mode="r") as tar:
        for info in tar:
            if not info.isfile():
                continue
            base = info.name.rsplit("/", 1)[-1]
            key, _, name = base.partition(".")
            out.setdefault(key, {})[name] = tar.extractfile(info).read()
    return out
