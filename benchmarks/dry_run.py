"""The dry run against the builds it predicts (issue 46):

    .venv/bin/python benchmarks/dry_run.py                        # every case
    .venv/bin/python benchmarks/dry_run.py --backends pyrender    # one backend

Cases: the 12 shared PartNet-Mobility objects with the 57-button remote (every limited
revolute/prismatic joint, one augmented variant each) and asset_specs/demo.toml's
procedural objects, each at two sizes (8 views of 64 px, 16 views of 128 px) on
pyrender and on Cycles (8 samples). For each: what `artgen build --dry-run` computes
(census, variants, views, calibration) and then the build with 2 workers, with its
own CPU time (this process and its workers: the fair comparison on a machine shared
with other work; the load average is recorded), the share of it spent on the plans it
refused (the failure records' CPU seconds), its CPU per kept view against the
calibration's per-view cost, and the samples QA's part_visible fails (none may: the
plan counts part pixels by QA's rule). Written to docs/results/dry_run.json;
benchmarks/results_tables.py makes the table of docs/benchmarks.md. Targets: variants
exact, CPU time and bytes within 25%, refusals under 5% of the CPU, CPU per kept view
within 1.5x the calibration's.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from artgen.builder import Build, load_recipe  # noqa: E402
from artgen.builder.cost import cpu_seconds, expect, forecast, timed_plan  # noqa: E402
from artgen.builder.recipe import parse_recipe  # noqa: E402
from artgen.files import write_json  # noqa: E402
from artgen.qa.checks import check_sample  # noqa: E402
from artgen.shards.folder import BuildFolder  # noqa: E402

RESULTS = ROOT / "docs" / "results" / "dry_run.json"
SHARED = ROOT.parent / "shared"
SIZES = {"small": (8, 64), "large": (16, 128)}
BACKENDS = {"pyrender": {}, "cycles": {"samples": 8}}
WORKERS = 2


def shared_root(into: Path) -> Path:
    """The 12 shared objects and the remote, copied into one root."""
    for folder in [*sorted((SHARED / "partnet_mobility").iterdir()),
                   SHARED / "partnet_mobility_many_parts" / "100809"]:
        if folder.is_dir():
            shutil.copytree(folder, into / folder.name)
    return into


def recipe_for(case: str, size: str, backend: str, root: Path):
    views, px = SIZES[size]
    common = {"plan": {"views": views, "camera": {"width": px, "height": px}},
              "render": {"backend": backend, "settings": BACKENDS[backend]}}
    if case == "procedural":
        base = load_recipe(ROOT / "asset_specs" / "demo.toml")
        return dataclasses.replace(
            base, plan=dataclasses.replace(base.plan, views=views, camera=dataclasses.replace(
                base.plan.camera, width=px, height=px)),
            render=dataclasses.replace(base.render, backend=backend,
                                       settings=BACKENDS[backend]))
    return parse_recipe({"name": f"shared_{size}_{backend}", "objects": {
        "source": "partnet", "data_root": str(root)}, "variants": {"per_joint": 1},
        **common}, "dry_run.toml")


def predict(recipe, out: Path, census_dir: Path) -> dict:
    """The dry run's figures, as `artgen build --dry-run --workers 2 --object-passes 0`
    computes them (every joint checked: the views can be exact)."""
    t = time.perf_counter()
    plan, planning_s = timed_plan(recipe, out)
    _, expected = expect(plan, WORKERS, str(census_dir), passes=None)
    cal, est = forecast(plan, expected, WORKERS, planning_s=planning_s)
    return {"variants": round(est.variants, 1), "views": round(est.views),
            "shards": round(est.shards, 1),
            "cpu_s": [round(x, 1) for x in (est.cpu_seconds.mean, est.cpu_seconds.low,
                                             est.cpu_seconds.high)],
            "bytes": [round(x) for x in (est.bytes.mean, est.bytes.low, est.bytes.high)],
            "parts_cpu_s": {"planning": round(planning_s, 1),
                            "refusing": round(expected.refusing_s, 1),
                            "worker_start": round(cal.cpu_startup_s, 1)},
            "jobs_measured": [m.key for m in cal.measured], "skipped": cal.skipped,
            "cpu_view_s": round(float(np.mean([m.cpu_view_s for m in cal.measured])), 4),
            "seconds": round(time.perf_counter() - t, 1)}


def build(recipe, out: Path) -> dict:
    wall, cpu = time.perf_counter(), cpu_seconds()
    summary = Build(recipe, out).run(workers=WORKERS, progress=False)
    wall, cpu = time.perf_counter() - wall, cpu_seconds() - cpu
    index = [json.loads(x) for x in (out / "index.jsonl").read_text().splitlines()]
    failed = (out / "failures.jsonl").read_text().splitlines() \
        if (out / "failures.jsonl").is_file() else []
    refused = sum(r["cpu_seconds"] for r in map(json.loads, failed) if r["stage"] == "plan")
    views = sum(e["views"] for e in index)
    folder = BuildFolder(out)
    hidden = [e.key for e in folder.index() if not next(
        r for r in check_sample(e.key, folder.sample(e.key)[1])
        if r.check == "part_visible").passed]
    return {"samples": summary.samples, "failures": summary.failures,
            "views": views, "shards": len(list(out.glob("*.tar"))),
            "bytes": sum(p.stat().st_size for p in out.glob("*.tar")),
            "cpu_s": round(cpu, 1), "wall_s": round(wall, 1),
            "refused_cpu_s": round(refused, 1), "refused_share": round(refused / cpu, 4),
            "cpu_per_view_s": round(cpu / max(views, 1), 4),
            "part_visible_failed": hidden}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", nargs="+", default=["shared", "procedural"])
    parser.add_argument("--sizes", nargs="+", default=list(SIZES))
    parser.add_argument("--backends", nargs="+", default=list(BACKENDS))
    args = parser.parse_args()
    record = json.loads(RESULTS.read_text()) if RESULTS.is_file() else {"rows": {}}
    work = Path(tempfile.mkdtemp(prefix="artgen-dry-"))
    try:
        root = shared_root(work / "root")
        for case in args.cases:
            for size in args.sizes:
                for backend in args.backends:
                    name = f"{case} {size} {backend}"
                    recipe = recipe_for(case, size, backend, root)
                    load = os.getloadavg()[0]
                    predicted = predict(recipe, work / f"plan_{name}", work / f"census_{size}")
                    made = build(recipe, work / f"build_{name}")
                    record["rows"][name] = {
                        "case": case, "size": list(SIZES[size]), "backend": backend,
                        "load_average": round(load, 2), "predicted": predicted,
                        "built": made,
                        "cpu_ratio": round(predicted["cpu_s"][0] / made["cpu_s"], 3),
                        "bytes_ratio": round(predicted["bytes"][0] / made["bytes"], 3),
                        "variants_ratio": round(predicted["variants"] / made["samples"], 3),
                        "view_cost_ratio": round(made["cpu_per_view_s"]
                                                 / predicted["cpu_view_s"], 3)}
                    print(name, json.dumps(record["rows"][name]), flush=True)
                    write_json(RESULTS, record)
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
