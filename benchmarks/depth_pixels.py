"""Every depth pixel against a ray cast: `python benchmarks/depth_pixels.py`.

For every shared real object and every joint the default recipe targets, 16 views of
variant 0 are rendered at each size on pyrender with and without edge rays
(render/edges.py), and on Cycles; each view is compared with an independent ray cast
of the posed object (artgen.render.raycast). Counted: pixels both see whose depth
differs by more than 0.01 (normalized units), the largest difference, and pixels only
one of them sees. Then pyrender's time per view with and without edge rays and the
bare colour render (the loop of benchmarks/render.py) on the microwave, interleaved.
Written to docs/results/depth_pixels.json; the tables in docs/benchmarks.md are made
from it by benchmarks/results_tables.py.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from artgen.assets import load_object  # noqa: E402
from artgen.augment import make_variant  # noqa: E402
from artgen.builder.jobs import target_joints  # noqa: E402
from artgen.builder.recipe import parse_recipe  # noqa: E402
from artgen.files import write_json  # noqa: E402
from artgen.render import get_renderer, plan_views  # noqa: E402
from artgen.render.plan import CameraConfig, PlanConfig  # noqa: E402
from artgen.render.raycast import depth_disagreement  # noqa: E402

SHARED = ROOT.parent / "shared" / "partnet_mobility"
OUT = ROOT / "docs" / "results" / "depth_pixels.json"


def variants(objects: list[str] | None = None):
    recipe = parse_recipe({"name": "depth-pixels"})
    for folder in sorted(p for p in SHARED.iterdir() if (p / "mobility.urdf").is_file()
                         and (not objects or p.name in objects)):
        obj = load_object(folder)
        for joint in target_joints(obj, recipe):
            yield make_variant(obj, joint, 0, seed=0)


def count(renderers: dict, sizes: list[int], views: int, cycles_sizes: list[int],
          objects: list[str] | None = None) -> list[dict]:
    rows = []
    measurer = get_renderer("pyrender")
    for variant in variants(objects):
        for size in sizes:
            plan = plan_views(variant, PlanConfig(views=views, camera=CameraConfig(size, size)),
                              measurer)
            for name, renderer in renderers.items():
                if name.startswith("cycles") and size not in cycles_sizes:
                    continue
                row = depth_disagreement(renderer.render(variant, plan), variant)
                rows.append({"object": variant.object.name, "joint": variant.joint,
                             "size": size, "renderer": name, **row})
                print(rows[-1], flush=True)
    return rows


def timing(size: int, views: int) -> dict:
    """Seconds per view on the microwave (benchmarks/render.py's loop): bare colour,
    artgen with and without edge rays."""
    from render import pyrender_times
    variant = make_variant(load_object(SHARED / "7128"), "joint_0", 0, seed=0)
    return {"size": size, **pyrender_times(variant, size, views)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[64, 128, 256, 512])
    parser.add_argument("--views", type=int, default=16)
    parser.add_argument("--cycles-samples", type=int, default=4,
                        help="Cycles samples (labels do not depend on them)")
    parser.add_argument("--no-cycles", action="store_true")
    parser.add_argument("--cycles-sizes", type=int, nargs="+", default=[64, 128],
                        help="sizes Cycles renders too (path tracing is the slow part)")
    parser.add_argument("--objects", nargs="*", help="only these shared objects; their "
                        "rows replace those kept in the results file")
    parser.add_argument("--renderers", nargs="*", help="only these of pyrender, "
                        "pyrender_no_edge_rays, cycles")
    parser.add_argument("--only", choices=["counts", "timing"],
                        help="redo one half and keep the other from the results file "
                        "(time on an idle machine)")
    args = parser.parse_args()
    keep = args.only or args.objects or args.renderers
    kept = json.loads(OUT.read_text()) if keep and OUT.is_file() else {}
    if args.only != "timing":
        renderers = {"pyrender": get_renderer("pyrender"),
                     "pyrender_no_edge_rays": get_renderer("pyrender", edge_rays=False)}
        if not args.no_cycles:
            renderers["cycles"] = get_renderer("cycles", samples=args.cycles_samples)
        if args.renderers:
            renderers = {k: v for k, v in renderers.items() if k in args.renderers}
        rows = count(renderers, args.sizes, args.views, args.cycles_sizes, args.objects)
        if args.objects or args.renderers:             # merged into the kept rows
            key = (lambda r: (r["object"], r["joint"], r["size"], r["renderer"]))
            rows = list({**{key(r): r for r in kept.get("rows", [])},
                         **{key(r): r for r in rows}}.values())
        kept.update(views_per_variant=args.views, tolerance=0.01, rows=rows)
        for r in renderers.values():
            r.close()
    if args.only != "counts":
        kept["timing_microwave_32_views"] = [timing(size, 32) for size in (256, 512)]
        for t in kept["timing_microwave_32_views"]:
            print(t)
    write_json(OUT, kept)


if __name__ == "__main__":
    main()
