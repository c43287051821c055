"""Files that survive crashes: atomic writes and append-only JSON-lines logs.

A reader never sees a half-written file: whole files go to a hidden temporary sibling
and are renamed into place. Logs are appended a whole line at a time and flushed; a
process killed mid-append leaves at most one torn last line, which readers skip and
the log's owner cuts off (``repair=True``) before appending again.
"""
from __future__ import annotations

import errno
import json
import os
import re
from contextlib import contextmanager
from pathlib import Path
from typing import Any, BinaryIO, Callable, Iterator

import numpy as np

from artgen.errors import DataError


@contextmanager
def atomic(path: str | Path) -> Iterator[BinaryIO]:
    """A file to write `path` through: a hidden temporary sibling, flushed to disk and
    renamed into place when the block ends, removed when it raises."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    tmp.unlink(missing_ok=True)          # a stale one, or a link planted in its place
    try:
        with os.fdopen(open_own(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL), "wb") as f:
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


MAX_DEPTH = 64                  # JSON/TOML nesting artgen parses (its own files need < 10)
OPEN, CLOSE = np.frombuffer(b"[{", np.uint8), np.frombuffer(b"]}", np.uint8)


def open_own(path: str | Path, flags: int) -> int:
    """A descriptor of a file artgen writes or repairs in a folder it owns, opened
    without following a symbolic link: a link there (planted, or a copy made with
    links) would make artgen write wherever it points. A DataError names it."""
    try:
        return os.open(path, flags | os.O_NOFOLLOW | getattr(os, "O_CLOEXEC", 0), 0o644)
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            raise DataError(f"{path}: is a symbolic link; artgen does not write through "
                            "links in the folders it owns (replace it with the file)"
                            ) from None
        raise


def nesting(text: str | bytes) -> int:
    """How deep brackets and braces nest in JSON or TOML text, quoted strings left out:
    checked before parsing, since the parsers recurse once per level."""
    raw = text.encode() if isinstance(text, str) else text
    raw = re.sub(rb'"(?:[^"\\\n]|\\.)*"' + rb"|'[^'\n]*'", b"", raw)
    marks = np.frombuffer(raw, np.uint8)
    step = np.isin(marks, OPEN).astype(np.int32) - np.isin(marks, CLOSE)
    return int(np.cumsum(step).max(initial=0))


def parse_json(data: str | bytes, where: str):
    """JSON of a file artgen reads, or a DataError naming `where` and the problem (bad
    JSON, or nesting deeper than MAX_DEPTH)."""
    if nesting(data) > MAX_DEPTH:
        raise DataError(f"{where}: JSON nested deeper than {MAX_DEPTH} levels")
    try:
        return json.loads(data)
    except (ValueError, RecursionError) as exc:
        raise DataError(f"{where}: not valid JSON ({exc})") from None


def read_jsonl(path: str | Path, repair: bool = False, where: str | None = None,
               parse: Callable[[dict, str], Any] | None = None) -> list:
    """The complete lines of a JSON-lines log ([] when it does not exist). A torn last
    line (a crash mid-append) is skipped; with `repair` (the log's one writer, before it
    appends) it is also cut off the file, which is never followed through a link. A
    line that is not a JSON record is a DataError naming the file (as `where` names it,
    the path by default) and line; `parse(record, "FILE:LINE")` types each record."""
    path = Path(path)
    where = str(path) if where is None else where
    if not os.path.lexists(path):
        return []
    fd = open_own(path, os.O_RDWR if repair else os.O_RDONLY)
    with os.fdopen(fd, "r+b" if repair else "rb") as f:
        data = f.read()
        good = data[:data.rfind(b"\n") + 1]
        if repair and len(good) != len(data):
            f.truncate(len(good))
    records = []
    for number, line in enumerate(good.decode(errors="replace").splitlines(), 1):
        if line.strip():
            record = parse_json(line, f"{where}:{number}")
            if not isinstance(record, dict):
                raise DataError(f"{where}:{number}: expected a JSON object, got "
                                f"{type(record).__name__}")
            records.append(record if parse is None else parse(record, f"{where}:{number}"))
    return records


def append_jsonl(path: str | Path, records: list[dict]) -> None:
    """Append whole lines, flushed to disk before returning (never through a link)."""
    if not records:
        return
    fd = open_own(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT)
    with os.fdopen(fd, "ab") as f:
        f.write("".join(json.dumps(r) + "\n" for r in records).encode())
        f.flush()
        os.fsync(f.fileno())
