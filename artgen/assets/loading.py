"""One way from a path to an object: a PartNet-format folder, a procedural spec or a
static mesh file (what the CLI takes and what a recipe's entries are)."""
from __future__ import annotations

import tempfile
from pathlib import Path

from artgen.assets.articulated import DEFAULT_CONTINUOUS_RANGE, ArticulatedObject
from artgen.assets.partnet import load_object
from artgen.assets.procedural import generate
from artgen.assets.specs import load_spec
from artgen.assets.static import DEFAULT_FACE_BUDGET, load_static


def load(path: str | Path, continuous_range: tuple[float, float] = DEFAULT_CONTINUOUS_RANGE,
         face_budget: int = DEFAULT_FACE_BUDGET, static: bool = False) -> ArticulatedObject:
    """The object at `path`: a spec ``.toml`` (generated with seed 0 into a temporary
    folder), a mesh file (a static object; also any missing path when `static`), or a
    PartNet-Mobility-format folder."""
    path = Path(path)
    if path.suffix == ".toml":
        path = generate(load_spec(path), 0, tempfile.mkdtemp(prefix="artgen-"))
    elif path.is_file() or static and not path.is_dir():
        return load_static(path, face_budget=face_budget)
    return load_object(path, continuous_range=continuous_range)
