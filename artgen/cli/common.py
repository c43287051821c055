"""What the command modules share: printing tables and numbers, KEY=VALUE settings."""
from __future__ import annotations

import argparse
import json
import math
import threading
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from artgen.errors import storage_error

#: set by `artgen.cli.main`'s Ctrl-C handler, so a Ctrl-C that a library swallowed (a
#: server's start catching everything) still stops a command that waits
INTERRUPTED = threading.Event()


def fmt(v, digits: int = 3) -> str:
    """A vector as ``[a, b, c]`` with `digits` significant digits (no ``-0``)."""
    return "[" + ", ".join(f"{x + 0.0:.{digits}g}" for x in np.asarray(v, float)) + "]"


def print_table(rows: list[dict], columns: list[tuple[str, str]]) -> None:
    """`rows` as aligned columns; `columns` are (key, title) pairs."""
    from artgen.text import table
    print(table(rows, columns))


def setting(text: str) -> tuple[str, object]:
    """KEY=VALUE with VALUE parsed as JSON when it is JSON (numbers, true, lists)."""
    key, sep, value = text.partition("=")
    if not sep or not key:
        raise argparse.ArgumentTypeError(f"'{text}': expected KEY=VALUE")
    try:
        return key.replace("-", "_"), json.loads(value)
    except json.JSONDecodeError:
        return key.replace("-", "_"), value


def whole(lo: int, hi: int | None = None):
    """An argparse type: a whole number in [lo, hi] (hi None: no upper bound), with a
    one-line error naming the range. Every count and index of the CLI uses it, and its
    help says the range."""
    def parse(text: str) -> int:
        try:
            n = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"'{text}' is not a whole number") from None
        if n < lo or (hi is not None and n > hi):
            span = f"in {lo}..{hi}" if hi is not None else f"{lo} or more"
            raise argparse.ArgumentTypeError(f"{n}: must be {span}")
        return n
    parse.__name__ = "count"            # argparse names the type in its messages
    return parse


def seconds(text: str) -> float:
    """An argparse type: a finite number of seconds > 0."""
    from artgen.processes import check_timeout
    try:
        return check_timeout(text, "")
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc).strip()) from None


def minutes(text: str) -> float:
    """An argparse type: a finite number of minutes > 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"'{text}': expected minutes, a number > 0") \
            from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"'{text}': expected a finite number of minutes > 0")
    return value


@contextmanager
def writing(folder: str | Path | None):
    """Around a command that writes into `folder`: a full disk, a quota or a read-only
    folder becomes a StorageError naming the folder (exit 3), not an errno alone."""
    try:
        yield
    except OSError as exc:
        full = storage_error(exc, folder) if folder is not None else None
        if full is None:
            raise
        raise full from exc


def folder(text: str) -> str:
    """An output folder argument: it may exist, but only as a folder."""
    if Path(text).exists() and not Path(text).is_dir():
        raise argparse.ArgumentTypeError(f"{text} exists and is not a folder")
    return text
