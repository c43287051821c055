"""Files that survive crashes: atomic writes and append-only JSON-lines logs.

A reader never sees a half-written file: whole files go to a hidden temporary sibling
and are renamed into place. Logs are appended a whole line at a time and flushed; a
process killed mid-append leaves at most one torn last line, which readers skip and
the log's owner cuts off (``repair=True``) before appending again.
"""
from __future__ import annotations

import json
import os
from contextlib import contextmanager
from pathlib import Path
from typing import BinaryIO, Iterator


@contextmanager
def atomic(path: str | Path) -> Iterator[BinaryIO]:
    """A file to write `path` through: a hidden temporary sibling, flushed to disk and
    renamed into place when the block ends, removed when it raises."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        with open(tmp, "wb") as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_bytes(path: str | Path, data: bytes) -> Path:
    """Write `data` to `path` atomically."""
    with atomic(path) as f:
        f.write(data)
    return Path(path)


def write_json(path: str | Path, data, indent: int | None = 1) -> Path:
    """`data` as JSON at `path`, atomically."""
    return write_bytes(path, json.dumps(data, indent=indent).encode())


def read_jsonl(path: str | Path, repair: bool = False) -> list[dict]:
    """The complete lines of a JSON-lines log ([] when it does not exist). A torn last
    line (a crash mid-append) is skipped; with `repair` (the log's one writer, before it
    appends) it is also cut off the file."""
    path = Path(path)
    if not path.exists():
        return []
    data = path.read_bytes()
    good = data[:data.rfind(b"\n") + 1]
    if repair and len(good) != len(data):
        with open(path, "r+b") as f:
            f.truncate(len(good))
    return [json.loads(line) for line in good.decode().splitlines() if line.strip()]


def append_jsonl(path: str | Path, records: list[dict]) -> None:
    """Append whole lines, flushed to disk before returning."""
    if not records:
        return
    with open(path, "ab") as f:
        f.write("".join(json.dumps(r) + "\n" for r in records).encode())
        f.flush()
        os.fsync(f.fileno())
