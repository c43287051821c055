"""Static pretraining data at scale: `python benchmarks/static.py`.

A folder of real-world-like meshes, built with asset_specs/static_pretrain.toml (32
views at 256x256 on pyrender, the paper's first-stage setting):

  * the two real PartNet-Mobility objects of ../shared/partnet_mobility as single GLB
    files (7128: microwave, 22.7k faces in 38 meshes; 40147: cabinet, 1.4k faces in
    57 textured meshes), when present;
  * the built-in procedural objects, frozen at rest, as GLB scenes (10-40 nodes each);
  * a dense scan-like mesh (PLY, 328k faces with vertex colours);
  * an over-budget mesh (GLB, 1.3M faces, decimated to the 500k face budget on load);
  * a scene of 300 nodes (GLB, boxes and cylinders).

Printed: load time per mesh kind, then views/s of whole builds (planning, rendering,
encoding, shards) with 1 and 2 local workers and with Ray at 1 and 2 workers, views/s
per core, and the cost of the paper's 760k meshes x 32 views in CPU core-hours.
"""
from __future__ import annotations

import argparse
import os
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
import trimesh

ROOT = Path(__file__).resolve().parents[1]
PARTNET = ROOT.parent / "shared" / "partnet_mobility"
PAPER_MESHES, PAPER_VIEWS = 760_000, 32


def _export_object(folder: Path, out: Path) -> None:
    from artgen.assets import load_object
    scene = trimesh.Scene()
    for link in load_object(folder).links.values():
        for i, part in enumerate(link.parts):
            scene.add_geometry(part.mesh, node_name=f"{link.name}_{i}")
    scene.export(out)


def make_meshes(folder: Path) -> dict[str, str]:
    """The benchmark's mesh folder; {file name: what it is}."""
    from artgen.assets import builtin_specs, generate
    folder.mkdir(parents=True)
    kinds = {}
    for pid in ("7128", "40147"):
        if (PARTNET / pid / "mobility.urdf").is_file():
            _export_object(PARTNET / pid, folder / f"partnet_{pid}.glb")
            kinds[f"partnet_{pid}.glb"] = "real PartNet-Mobility object"
    with tempfile.TemporaryDirectory() as tmp:
        for spec in builtin_specs():
            _export_object(generate(spec, 0, tmp), folder / f"{spec.name}.glb")
            kinds[f"{spec.name}.glb"] = "procedural object, frozen"
    rng = np.random.default_rng(0)
    dense = trimesh.creation.icosphere(subdivisions=7)
    dense.vertices *= 1 + 0.05 * rng.standard_normal((len(dense.vertices), 1))
    dense.visual.vertex_colors = (rng.uniform(60, 230, (len(dense.vertices), 4))
                                  ).astype(np.uint8)
    dense.export(folder / "dense_scan.ply")
    kinds["dense_scan.ply"] = f"dense scan-like mesh ({len(dense.faces)} faces)"
    huge = trimesh.creation.icosphere(subdivisions=8)
    huge.export(folder / "over_budget.glb")
    kinds["over_budget.glb"] = f"over the face budget ({len(huge.faces)} faces)"
    scene = trimesh.Scene()
    for i in range(300):
        shape = (trimesh.creation.box(rng.uniform(0.02, 0.1, 3)) if i % 2 else
                 trimesh.creation.cylinder(rng.uniform(0.01, 0.05), rng.uniform(0.05, 0.2)))
        scene.add_geometry(shape, node_name=f"n{i}",
                           transform=trimesh.transformations.translation_matrix(
                               rng.uniform(-0.5, 0.5, 3)))
    scene.export(folder / "many_nodes.glb")
    kinds["many_nodes.glb"] = "scene of 300 nodes"
    return kinds


def bench_load(folder: Path, kinds: dict[str, str]) -> None:
    from artgen.assets.static import load_static
    for name, what in kinds.items():
        t0 = time.perf_counter()
        obj = load_static(folder / name)
        faces = sum(len(p.mesh.faces) for link in obj.links.values() for p in link.parts)
        print(f"load {name:28s} {time.perf_counter() - t0:6.2f}s  {faces:7d} faces  ({what})",
              flush=True)


def bench_kinds(folder: Path, kinds: dict[str, str]) -> None:
    """Plan (pyrender's coverage pass) and render seconds per view, per mesh, in this
    process (one worker's view of it)."""
    from artgen.assets.static import load_static
    from artgen.augment import AugmentConfig, make_variant
    from artgen.builder import load_recipe
    from artgen.render import plan_views
    from artgen.render.pyrender_backend import PyrenderRenderer
    from artgen.variant import STATIC
    recipe = load_recipe(ROOT / "asset_specs" / "static_pretrain.toml", data_root=str(folder))
    renderer = PyrenderRenderer()
    for name in kinds:
        variant = make_variant(load_static(folder / name), STATIC, 0, 0, AugmentConfig())
        t0 = time.perf_counter()
        plan = plan_views(variant, recipe.plan, renderer)
        t1 = time.perf_counter()
        views = renderer.render(variant, plan)
        views.all_members()
        t2 = time.perf_counter()
        n = len(plan.views)
        print(f"{name:28s} plan {(t1 - t0) / n:.3f} s/view, render + encode "
              f"{(t2 - t1) / n:.3f} s/view", flush=True)
    renderer.close()


def bench_build(folder: Path, work: Path, runs) -> dict:
    from artgen.builder import Build, load_recipe
    recipe = load_recipe(ROOT / "asset_specs" / "static_pretrain.toml", data_root=str(folder))
    recipe.shards.samples_per_shard = 1      # balanced over workers: meshes differ 1000x
    # one rasterizer thread per worker (llvmpipe would use every core in each worker),
    # one worker per core: as on a render farm, and x1 / x2 is then 1 / 2 cores
    os.environ.setdefault("LP_NUM_THREADS", "1")
    rates = {}
    for executor, workers in runs:
        out = work / f"{executor}{workers}"
        t0 = time.perf_counter()
        summary = Build(recipe, out).run(workers, executor, progress=False)
        seconds = time.perf_counter() - t0
        views = summary.samples * summary.views
        rates[executor, workers] = views / seconds
        print(f"build {executor} x{workers}: {summary.samples} meshes, {views} views at "
              f"{recipe.plan.camera.width}px in {seconds:.1f}s = {views / seconds:.1f} views/s "
              f"({summary.failures} failed; start-up and planning included)", flush=True)
        shutil.rmtree(out)
        if executor == "ray":       # the next run starts a Ray with its own CPU count
            import ray
            ray.shutdown()
    return rates


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", nargs="+", default=["local:1", "local:2", "ray:1", "ray:2"],
                        help="executor:workers builds to time")
    args = parser.parse_args()
    runs = [(r.split(":")[0], int(r.split(":")[1])) for r in args.runs]
    work = Path(tempfile.mkdtemp(prefix="artgen-static-"))
    try:
        kinds = make_meshes(work / "meshes")
        bench_load(work / "meshes", kinds)
        bench_kinds(work / "meshes", kinds)
        rates = bench_build(work / "meshes", work, runs)
        if ("local", 1) in rates:
            per_core = rates["local", 1]
            hours = PAPER_MESHES * PAPER_VIEWS / per_core / 3600
            print(f"pyrender: {per_core:.1f} views/s per core (1 worker, 1 rasterizer "
                  f"thread); the paper's {PAPER_MESHES} meshes x {PAPER_VIEWS} views = "
                  f"{hours:,.0f} core-hours on this mix")
        for executor in ("local", "ray"):
            if (executor, 1) in rates and (executor, 2) in rates:
                print(f"{executor}: 2 workers over 1: "
                      f"{rates[executor, 2] / rates[executor, 1]:.2f}x")
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
