"""What the command modules share: printing tables and numbers, KEY=VALUE settings."""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def fmt(v, digits: int = 3) -> str:
    """A vector as ``[a, b, c]`` with `digits` significant digits (no ``-0``)."""
    return "[" + ", ".join(f"{x + 0.0:.{digits}g}" for x in np.asarray(v, float)) + "]"


def print_table(rows: list[dict], columns: list[tuple[str, str]]) -> None:
    """`rows` as aligned columns; `columns` are (key, title) pairs."""
    widths = [max(len(title), *(len(str(r[key])) for r in rows)) for key, title in columns]
    print("  ".join(t.ljust(w) for (_, t), w in zip(columns, widths)))
    for r in rows:
        print("  ".join(str(r[k]).ljust(w) for (k, _), w in zip(columns, widths)))


def setting(text: str) -> tuple[str, object]:
    """KEY=VALUE with VALUE parsed as JSON when it is JSON (numbers, true, lists)."""
    key, sep, value = text.partition("=")
    if not sep or not key:
        raise argparse.ArgumentTypeError(f"'{text}': expected KEY=VALUE")
    try:
        return key.replace("-", "_"), json.loads(value)
    except json.JSONDecodeError:
        return key.replace("-", "_"), value


def folder(text: str) -> str:
    """An output folder argument: it may exist, but only as a folder."""
    if Path(text).exists() and not Path(text).is_dir():
        raise argparse.ArgumentTypeError(f"{text} exists and is not a folder")
    return text
