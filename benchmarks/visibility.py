"""Plans by the visibility map against plans by search (issue 55):

    .venv/bin/python benchmarks/visibility.py                      # every case
    .venv/bin/python benchmarks/visibility.py --cases shared --sizes small

Cases: the 12 shared PartNet-Mobility objects with the 57-button remote, and
asset_specs/demo.toml's procedural objects; every limited revolute/prismatic joint,
variant 0 (augmented), at two sizes (8 views of 64 px, 16 views of 128 px). Each
joint is planned twice in one process, with ``plan.visibility = "search"`` (every
draw measured: artgen before plan version 2) and ``"map"`` (the default), each mode
with its own renderer, so its visibility map is made as a build's worker makes it.
For each: the joints each mode plans and refuses, how many plans are the same to the
camera, the CPU seconds of each mode, on the joints it refuses and in all. Written to
docs/results/visibility.json; benchmarks/results_tables.py makes the table of
docs/benchmarks.md. Targets: the same outcome for every joint, the same plan wherever
the map is only a speed-up, the CPU of refusals cut to a small share.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from dry_run import SIZES, recipe_for, shared_root  # noqa: E402

from artgen.builder.draw import draw_variant  # noqa: E402
from artgen.builder.jobs import load_entry, plan_build, target_joints  # noqa: E402
from artgen.files import write_json  # noqa: E402
from artgen.render import get_renderer  # noqa: E402
from artgen.render.plan import PlanError  # noqa: E402

RESULTS = ROOT / "docs" / "results" / "visibility.json"
MODES = ("search", "map")


def objects(recipe, work: Path):
    """(name, loaded object) of the recipe's objects, as a build's worker loads them
    (procedural ones generated into `work`)."""
    plan = plan_build(recipe, work)
    return [(o.name, load_entry(o.folder, recipe)) for o in plan.objects if not o.error]


def plan_all(recipe, objs, mode: str) -> dict:
    """Every target joint's variant 0 planned in `mode`: outcome, plan, CPU seconds."""
    recipe = dataclasses.replace(recipe, plan=dataclasses.replace(recipe.plan,
                                                                  visibility=mode))
    out = {}
    with get_renderer("pyrender") as renderer:
        for name, obj in objs:
            for joint in target_joints(obj, recipe):
                cpu = time.process_time()
                try:
                    _, plan = draw_variant(obj, joint, 0, recipe.seed,
                                           recipe.variants.augment_config(), None,
                                           recipe.joints.others, recipe.plan, renderer)
                    views, why = [v.record() for v in plan.views], ""
                except PlanError as exc:
                    views, why = None, exc.reason
                out[f"{name}/{joint}"] = {"views": views, "why": why,
                                          "cpu_s": time.process_time() - cpu}
        out["_passes"] = renderer.passes
    return out


def compare(runs: dict[str, dict]) -> dict:
    search, by_map = runs["search"], runs["map"]
    keys = [k for k in search if not k.startswith("_")]
    planned = {m: [k for k in keys if runs[m][k]["views"] is not None] for m in MODES}
    refused = {m: [k for k in keys if runs[m][k]["views"] is None] for m in MODES}
    return {
        "joints": len(keys),
        "planned": {m: len(planned[m]) for m in MODES},
        "same_outcome": sum((search[k]["views"] is None) == (by_map[k]["views"] is None)
                            for k in keys),
        "same_plan": sum(search[k]["views"] == by_map[k]["views"] for k in planned["search"]),
        "outcome_differs": [k for k in keys if (search[k]["views"] is None)
                            != (by_map[k]["views"] is None)],
        "plan_differs": [k for k in planned["search"] if search[k]["views"] != by_map[k]["views"]],
        "cpu_s": {m: round(sum(runs[m][k]["cpu_s"] for k in keys), 1) for m in MODES},
        "refused_cpu_s": {m: round(sum(runs[m][k]["cpu_s"] for k in refused[m]), 1)
                          for m in MODES},
        "planned_cpu_s": {m: round(sum(runs[m][k]["cpu_s"] for k in planned[m]), 1)
                          for m in MODES},
        "label_passes": {m: runs[m]["_passes"] for m in MODES},
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", nargs="+", default=["shared", "procedural"])
    parser.add_argument("--sizes", nargs="+", default=list(SIZES))
    args = parser.parse_args()
    record = json.loads(RESULTS.read_text()) if RESULTS.is_file() else {"rows": {}}
    work = Path(tempfile.mkdtemp(prefix="artgen-visibility-"))
    try:
        root = shared_root(work / "root")
        for case in args.cases:
            for size in args.sizes:
                recipe = recipe_for(case, size, "pyrender", root)
                objs = objects(recipe, work / f"objects_{case}")
                runs = {m: plan_all(recipe, objs, m) for m in MODES}
                name = f"{case} {size}"
                record["rows"][name] = {"case": case, "size": list(SIZES[size]),
                                        **compare(runs)}
                print(name, json.dumps(record["rows"][name]), flush=True)
                write_json(RESULTS, record)
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
