"""The data folders artgen ships: ``asset_specs/``, ``blender_scripts/``, ``configs/``.

They live at the top of the source tree and are packed into wheels as
``artgen/data/<name>`` (see pyproject.toml), so an installed artgen finds them
through importlib.resources and a source checkout (or an editable install) finds
them beside the package.
"""
from __future__ import annotations

from importlib.resources import files
from pathlib import Path

from artgen.errors import ArtgenError

FOLDERS = ("asset_specs", "blender_scripts", "configs")


def folder(name: str) -> Path:
    """The shipped folder `name` (one of FOLDERS)."""
    if name not in FOLDERS:
        raise ValueError(f"'{name}' is not a shipped folder ({', '.join(FOLDERS)})")
    installed = Path(str(files("artgen") / "data" / name))
    if installed.is_dir():
        return installed
    checkout = Path(__file__).resolve().parent.parent / name
    if checkout.is_dir():
        return checkout
    raise ArtgenError(f"artgen's {name}/ folder is missing (looked in {installed} and "
                      f"{checkout}); reinstall artgen")

