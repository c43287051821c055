"""Dataclass configs from TOML tables, checked field by field.

Each field's type is taken from its default (a nested dataclass is a sub-table);
unknown fields and wrong types are SpecErrors naming the file and the dotted field.
Recipes and LARM training configs share this.
"""
from __future__ import annotations

import dataclasses
import tomllib
from pathlib import Path
from typing import Any, get_type_hints

from artgen.errors import SpecError


def read_toml(path: str | Path, what: str) -> dict:
    """The table of a TOML file; a missing file, bytes that are not UTF-8 and bad
    TOML are SpecErrors naming the file (`what`: "recipe", "config", "spec")."""
    path = Path(path)
    try:
        return tomllib.loads(path.read_bytes().decode("utf-8"))
    except FileNotFoundError:
        raise SpecError(path, "-", f"no such {what} (file does not exist)") from None
    except IsADirectoryError:
        raise SpecError(path, "-", f"is a folder, not a {what} file") from None
    except UnicodeDecodeError as exc:
        raise SpecError(path, "-", f"not UTF-8 text ({exc.reason} at byte {exc.start})"
                        ) from None
    except tomllib.TOMLDecodeError as exc:
        raise SpecError(path, "-", f"not valid TOML: {exc}") from None


def _convert(path: str, name: str, value: Any, default: Any, hint: Any):
    """`value` from TOML as the type of `default` (a dataclass is parsed recursively)."""
    if dataclasses.is_dataclass(default):
        if not isinstance(value, dict):
            raise SpecError(path, name, f"expected a table, got {value!r}")
        return parse_table(type(default), value, path, name + ".")
    if isinstance(default, bool):
        ok = isinstance(value, bool)
    elif isinstance(default, int) and hint is int:
        ok = isinstance(value, int) and not isinstance(value, bool)
    elif isinstance(default, (int, float)):
        ok = isinstance(value, (int, float)) and not isinstance(value, bool)
        value = float(value) if ok else value
    elif isinstance(default, str) or default is None:
        ok = isinstance(value, str)
    elif isinstance(default, tuple):
        ok = isinstance(value, list) and all(
            isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)
        value = tuple(float(v) for v in value) if ok else value
        if ok and len(default) == 2 and len(value) != 2:
            raise SpecError(path, name, f"expected [min, max], got {list(value)}")
    elif isinstance(default, list):
        ok = isinstance(value, list)
    elif isinstance(default, dict):
        ok = isinstance(value, dict)
    else:
        ok = True
    if not ok:
        raise SpecError(path, name, f"expected {type(default).__name__}, got {value!r}")
    return value


def parse_table(cls, table: dict, path: str, prefix: str = ""):
    """An instance of dataclass `cls` from a TOML table (defaults for missing fields)."""
    defaults = cls()
    names = {f.name for f in dataclasses.fields(cls) if f.name != "path"}
    hints = get_type_hints(cls)
    kwargs = {}
    for key, value in table.items():
        if key not in names:
            raise SpecError(path, prefix + key,
                            f"unknown field (expected one of {', '.join(sorted(names))})")
        kwargs[key] = _convert(path, prefix + key, value, getattr(defaults, key),
                               hints.get(key))
    return cls(**kwargs)
