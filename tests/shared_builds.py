"""Builds made once per test run and read by several test files.

Under pytest-xdist every worker asks for the same build; the first to take the lock
builds it in the run's shared temporary folder, the others wait and read it. Tests
never write into a shared build: one that edits a build copies it first.
"""
from __future__ import annotations

import fcntl
import tomllib
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def _demo() -> dict:
    """The demo recipe on two of its objects, one variant per joint, 16 views at 64 px."""
    table = tomllib.loads((REPO / "asset_specs" / "demo.toml").read_text())
    table["objects"]["specs"] = ["refrigerator", "storage_furniture"]
    table["variants"]["per_joint"] = 1
    table["plan"]["camera"] = {"width": 64, "height": 64}
    table["split"] = {"test_share": 0.0}
    table["shards"] = {"samples_per_shard": 2}
    return table


def _paired() -> dict:
    """One refrigerator variant, 8 cameras at q = 0, 0.25, 0.5, 0.75, 1, 64 px."""
    table = tomllib.loads((REPO / "asset_specs" / "demo.toml").read_text())
    table["objects"]["specs"] = ["refrigerator"]
    table["joints"] = {"types": ["revolute"]}
    table["variants"]["per_joint"] = 1
    table["plan"] = {"mode": "paired", "views": 8, "camera": {"width": 64, "height": 64}}
    table["split"] = {"test_share": 0.0}
    return table


def _real(root: Path) -> dict:
    """Every target joint of every shared PartNet-Mobility object, one variant, 16
    views at 128 px."""
    return {"name": "real", "objects": {"source": "partnet", "data_root": str(root)},
            "variants": {"per_joint": 1},
            "plan": {"views": 16, "camera": {"width": 128, "height": 128}}}


def shared_build(tmp_path_factory, name: str, partnet_root: Path | None = None) -> Path:
    """The build `name` (demo, paired or real) of this test run, made on first use."""
    from artgen.builder import Build
    from artgen.builder.recipe import parse_recipe
    table = {"demo": _demo, "paired": _paired}[name]() if name != "real" else \
        _real(partnet_root)
    base = tmp_path_factory.getbasetemp()
    shared = base.parent if base.name.startswith("popen-gw") else base
    out, done = shared / f"shared-{name}", shared / f"shared-{name}.done"
    with open(shared / f"shared-{name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not done.exists():
            Build(parse_recipe(table, f"{name}.toml"), out).run(workers=2, progress=False)
            done.touch()
    return out
