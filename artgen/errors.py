"""Errors that name the file and the element that is wrong."""
from __future__ import annotations

from pathlib import Path


class ArtgenError(Exception):
    """Base class of artgen's own errors."""


class AssetError(ArtgenError):
    """An asset (URDF, mesh, spec) that cannot be used, with where the problem is.

    `path` is the file, `element` a short description of the element (for example
    ``<joint name="joint_0">``), `line` the source line when known.
    """

    def __init__(self, path: str | Path, problem: str, element: str | None = None,
                 line: int | None = None):
        self.path = str(path)
        self.problem = problem
        self.element = element
        self.line = line
        where = self.path + (f":{line}" if line else "")
        what = f" {element}:" if element else ""
        super().__init__(f"{where}:{what} {problem}")


class SpecError(ArtgenError):
    """A declarative spec or recipe with a bad field; names the file and the field."""

    def __init__(self, path: str | Path, field: str, problem: str):
        self.path = str(path)
        self.field = field
        self.problem = problem
        super().__init__(f"{path}: field '{field}': {problem}")


class DataError(ArtgenError):
    """A build folder, shard or sample that cannot be used; names the file and why."""
