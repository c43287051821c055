"""The paper recipe's cost on a farm: `python benchmarks/farm.py`.

What `artgen build asset_specs/larm_paper.toml --dry-run` computes, kept: the recipe
planned over the shared real objects (../shared/partnet_mobility), their census (which
target joints can be planned) and the dry run's calibration (`--calibrate` jobs drawn
across objects and categories, each rendered with the recipe's views on its backend:
Cycles, 512 px, 64 samples, and a worker started), as ranges over those jobs
(`artgen.builder.cost.expect` and `forecast`, as the dry run calls them). Then
the same recipe planned over a PartNet-Mobility-sized root (2,346 folders, object k a
copy of shared object k mod 12, as benchmarks/plan.py makes it), each copy's jobs as
likely to plan as its original's, costed at the same rates for a farm of `--farm`
worker processes. Written to
docs/results/farm.json; the tables in docs/benchmarks.md and the README's line are
made from it by benchmarks/results_tables.py.
"""
from __future__ import annotations

import argparse
import dataclasses
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from artgen import resources  # noqa: E402
from artgen.assets.partnet_folder import PartNetFolder  # noqa: E402
from artgen.builder import load_recipe  # noqa: E402
from artgen.builder.cost import Cost, Expected, build_work, expect, forecast, \
    timed_plan  # noqa: E402
from artgen.files import write_json  # noqa: E402
from plan import SHARED, synthetic_root  # noqa: E402

OUT = ROOT / "docs" / "results" / "farm.json"


def _over(recipe, root: Path):
    """`recipe` with its objects read from `root`."""
    return dataclasses.replace(recipe, objects=dataclasses.replace(recipe.objects,
                                                                   data_root=str(root)))


def _costs(name: str, folders: int, plan, est: Cost) -> dict:
    objects = {j.object for j in plan.jobs}
    hours = est.core_hours
    return {"root": name, "folders": folders, "objects_in_recipe": len(objects),
            "target_joints": len({(j.object, j.joint) for j in plan.jobs}),
            "variants": round(est.variants), "views": round(est.views),
            "bytes": round(est.bytes.mean),
            "core_hours": round(hours.mean, 1),
            "core_hours_range": [round(hours.low, 1), round(hours.high, 1)],
            "core_hours_per_object_in_recipe": round(hours.mean / max(1, len(objects)), 2),
            "bytes_per_object_in_recipe": round(est.bytes.mean / max(1, len(objects)))}


def _copies(expected: Expected, plan, big, originals: list[str]) -> Expected:
    """What `expected` says of `plan`'s jobs, said of the copies' jobs in `big`."""
    chance = {(j.object, j.joint, j.index): expected.weight[j.key] for j in plan.jobs}
    weight = {j.key: chance.get((originals[int(j.object) % len(originals)], j.joint,
                                 j.index), 0.0) for j in big.jobs}
    return Expected(weight, [], expected.refusing_s * len(big.jobs) / len(plan.jobs))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--objects", type=int, default=2346, help="size of the big root")
    parser.add_argument("--workers", type=int, default=2, help="census workers")
    parser.add_argument("--farm", type=int, default=64, help="the farm's worker processes")
    parser.add_argument("--calibrate", type=int, default=4, help="jobs calibrated")
    args = parser.parse_args()
    recipe = load_recipe(resources.folder("asset_specs") / "larm_paper.toml",
                         data_root=str(SHARED))
    with tempfile.TemporaryDirectory() as tmp:
        plan, planning_s = timed_plan(recipe, Path(tmp) / "shared")
        _, expected = expect(plan, args.workers, progress=True)
        cal, est = forecast(plan, expected, args.farm, planning_s=planning_s,
                            jobs=args.calibrate)
        print(f"calibration on {[m.key for m in cal.measured]}: "
              f"{cal.view_s.text()} s/view, {cal.bytes_per_view.text(1e-3)} kB/view")
        originals = [f.path.name for f in PartNetFolder.under(SHARED)]
        shared = _costs("the shared objects", len(originals), plan, est)
        big_root = synthetic_root(args.objects, Path(tmp) / "root")
        big, big_planning_s = timed_plan(_over(recipe, big_root), Path(tmp) / "big")
        sized = _costs("PartNet-Mobility-sized", args.objects, big, cal.cost(build_work(
            big, _copies(expected, plan, big, originals), args.farm,
            planning_s=big_planning_s)))
    counts = expected.counts
    result = {"recipe": recipe.name, "backend": recipe.render.backend,
              "settings": recipe.render.settings,
              "size": [recipe.plan.camera.width, recipe.plan.camera.height],
              "views_per_variant": recipe.plan.total_views, "farm_workers": args.farm,
              "calibrated_on": [m.key for m in cal.measured],
              "skipped": cal.skipped,
              "seconds_per_view": round(cal.view_s.mean, 3),
              "bytes_per_view": round(cal.bytes_per_view.mean),
              "worker_start_s": round(cal.cpu_startup_s, 1),
              "plannable": counts.plannable, "refused": counts.refused,
              "unchecked": counts.unchecked, "roots": [shared, sized]}
    for r in result["roots"]:
        print(r)
    write_json(OUT, result)
    print(f"written to {OUT}")


if __name__ == "__main__":
    main()
