"""Census time per object: `python benchmarks/census.py`.

The census of the recipe defaults (32 views at 256 px) over the 12 shared real objects
and the remote with 57 buttons, one worker, under the default per-object bound (label
passes: work, not seconds) and without one: seconds per object (median, p95, max), the
label passes each object took, and what the bound left unchecked.
Written to docs/results/census.json (tables: benchmarks/results_tables.py).
"""
from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from artgen.builder.census import OBJECT_PASSES, run_census  # noqa: E402
from artgen.builder.recipe import Recipe  # noqa: E402
from artgen.files import write_json  # noqa: E402

SHARED = ROOT.parent / "shared"
OUT = ROOT / "docs" / "results" / "census.json"


def folders() -> list[Path]:
    real = sorted(p for p in (SHARED / "partnet_mobility").iterdir()
                  if (p / "mobility.urdf").is_file())
    return real + [SHARED / "partnet_mobility_many_parts" / "100809"]


def run(passes: int | None) -> dict:
    recipe = Recipe(name="census")
    recipe.objects.source = "partnet"
    with tempfile.TemporaryDirectory() as tmp:
        started = time.perf_counter()
        census = run_census(SHARED, recipe, Path(tmp), workers=1, folders=folders(),
                            passes=passes)
        wall = time.perf_counter() - started
    times = np.array([r["seconds"] for r in census.rows])
    return {"object_passes_bound": passes, "objects": len(census.rows),
            "wall_seconds": round(wall, 1),
            "per_object_seconds": {"median": round(float(np.median(times)), 2),
                                   "p95": round(float(np.percentile(times, 95)), 2),
                                   "max": round(float(times.max()), 2)},
            "rows": [{"id": r["id"], "category": r["category"], "seconds": round(r["seconds"], 2),
                      "label_passes": r["label_passes"],
                      "targets": len(r["targets"]), "checked": len(r["plans"]),
                      "plannable": sum(p["ok"] for p in r["plans"]),
                      "unchecked": len(r["unchecked"])} for r in census.rows]}


def main() -> None:
    results = {"recipe": "defaults (32 views, 256 px)", "workers": 1,
               "runs": [run(OBJECT_PASSES), run(None)]}
    for r in results["runs"]:
        print({k: v for k, v in r.items() if k != "rows"})
    write_json(OUT, results)


if __name__ == "__main__":
    main()
