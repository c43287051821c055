"""Planning a PartNet-Mobility-sized root: `python benchmarks/plan.py [--objects 2346]`.

A synthetic root of that many object folders, each a copy of one of the shared real
objects (../shared/partnet_mobility) under a new name: its mobility.urdf, meta.json
and semantics.txt copied, its meshes and images linked. Printed, and written to
docs/results/plan.json: the time `plan_build` takes over the whole root (every object
read from its files, the jobs, splits and shards), per object, against a full load of
each shared object (meshes and textures: what planning did before), and the ratio.
"""
from __future__ import annotations

import argparse
import os
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared" / "partnet_mobility"
sys.path.insert(0, str(ROOT))

from artgen.assets import load_object  # noqa: E402
from artgen.assets.partnet_folder import PartNetFolder  # noqa: E402
from artgen.builder.jobs import plan_build  # noqa: E402
from artgen.builder.recipe import parse_recipe  # noqa: E402
from artgen.files import write_json  # noqa: E402


def synthetic_root(objects: int, into: Path) -> Path:
    """`objects` folders, object k a copy of shared object k mod 12."""
    sources = [f.path for f in PartNetFolder.under(SHARED)]
    for k in range(objects):
        source, folder = sources[k % len(sources)], into / f"{k:05d}"
        folder.mkdir(parents=True)
        for name in (PartNetFolder.URDF, PartNetFolder.META, PartNetFolder.SEMANTICS):
            if (source / name).is_file():
                shutil.copy(source / name, folder / name)
        for name in (PartNetFolder.MESHES, PartNetFolder.IMAGES):
            if (source / name).is_dir():
                os.symlink(source / name, folder / name)
    return into


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--objects", type=int, default=2346)
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "results" / "plan.json")
    args = parser.parse_args()
    if not (SHARED / "7128" / "mobility.urdf").is_file():
        sys.exit(f"no shared PartNet-Mobility objects at {SHARED}")
    with tempfile.TemporaryDirectory() as tmp:
        root = synthetic_root(args.objects, Path(tmp) / "root")
        recipe = parse_recipe({"name": "plan", "objects": {"source": "partnet",
                                                           "data_root": str(root)}}, "plan")
        t0 = time.perf_counter()
        plan = plan_build(recipe, Path(tmp) / "build")
        planned = time.perf_counter() - t0
    loads = []
    for folder in PartNetFolder.under(SHARED):
        t0 = time.perf_counter()
        load_object(folder.path)
        loads.append(time.perf_counter() - t0)
    full = statistics.fmean(loads)
    per_object = planned / args.objects
    result = {"objects": args.objects, "jobs": len(plan.jobs), "shards": len(plan.shards),
              "plan_seconds": round(planned, 2), "plan_ms_per_object": round(1e3 * per_object, 2),
              "full_load_ms_per_object": round(1e3 * full, 1),
              "full_load_ms_max": round(1e3 * max(loads), 1),
              "full_load_over_plan": round(full / per_object, 1),
              "full_loads_for_the_root_minutes": round(full * args.objects / 60, 1)}
    print(f"plan_build over {args.objects} objects: {planned:.1f} s "
          f"({1e3 * per_object:.2f} ms per object; {len(plan.jobs)} jobs, "
          f"{len(plan.shards)} shards)")
    print(f"a full load of a shared object: {1e3 * full:.0f} ms on average "
          f"(max {1e3 * max(loads):.0f}): {full / per_object:.0f}x the plan's time per "
          f"object; loading {args.objects} objects would take "
          f"{full * args.objects / 60:.1f} min")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    write_json(args.out, result)
    print(f"written to {args.out}")


if __name__ == "__main__":
    main()
