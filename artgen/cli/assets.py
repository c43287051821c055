"""`artgen assets inspect|generate`, `artgen variants`, `artgen render`: one object at a
time, for looking at what the build will see."""
from __future__ import annotations

import json
import os
import time
from pathlib import Path

from artgen.cli.common import fmt, folder, print_table, seconds, setting, whole, writing
from artgen.assets.infinigen import TIMEOUT_S as INFINIGEN_TIMEOUT_S
from artgen.builder.census import OBJECT_PASSES
from artgen.errors import UsageError


def joint_table(obj) -> list[dict]:
    """One row per joint, as `assets inspect` prints it."""
    rows, moved = [], obj.moved_summary()
    for j in obj.joint_order():
        unit = "rad" if j.type in ("revolute", "continuous") else ""
        if j.type == "fixed":
            limits = "-"
        elif j.limited:
            limits = f"[{j.lower:.4g}, {j.upper:.4g}] {unit}".strip()
        else:
            limits = f"none (range [{j.lower:.4g}, {j.upper:.4g}] {unit})"
        labels = "/".join(x for x in (j.label, obj.links[j.child].label) if x)
        rows.append({"name": j.name, "type": j.type, "parent": j.parent, "child": j.child,
                     "axis": "-" if j.type == "fixed" else fmt(j.axis),
                     "origin": "-" if j.type == "fixed" else fmt(j.origin),
                     "limits": limits, "moves": _moves(*moved[j.name]),
                     "labels": labels or "-"})
    return rows


def _moves(first: list[str], count: int) -> str:
    """The links a joint moves: all of them, or the first few and how many in all."""
    names = ",".join(first)
    return names if count <= len(first) else f"{names},... ({count} links)"


def cmd_inspect(args) -> int:
    from artgen.assets import load
    from artgen.assets.meshes import has_texture, material_key
    t0 = time.perf_counter()
    obj = load(args.path)
    seconds = time.perf_counter() - t0
    parts = [p for link in obj.links.values() for p in link.parts]
    groups = {material_key(p.mesh) for p in parts}
    summary = {
        "object": obj.name, "category": obj.category or "?", "source": obj.source,
        "links": len(obj.links),
        "links_with_geometry": sum(bool(link.parts) for link in obj.links.values()),
        "mesh_pieces": len(parts), "faces": int(sum(len(p.mesh.faces) for p in parts)),
        "textured_pieces": sum(1 for p in parts if has_texture(p.mesh)),
        "texture_images": sum(1 for g in groups if g.startswith("image:")),
        "material_groups": len(groups),
        "doubled_faces_removed": obj.meta.get("doubled_faces_removed", 0),
        "load_seconds": round(seconds, 3),
    }
    rows = joint_table(obj)
    if args.json:
        print(json.dumps({"summary": summary, "joints": rows, "warnings": obj.warnings},
                         indent=2))
        return 0
    print(f"{obj.name}  {summary['category']}  ({obj.source})")
    print(", ".join(f"{k.replace('_', ' ')}: {v}" for k, v in summary.items()
                    if k not in ("object", "category", "source")))
    print()
    print_table(rows, [("name", "joint"), ("type", "type"), ("parent", "parent"),
                       ("child", "child"), ("axis", "axis (world)"),
                       ("origin", "origin (world)"), ("limits", "limits"),
                       ("moves", "moves links"), ("labels", "labels")])
    print()
    lo, hi = obj.bounds()
    print(f"bounds at rest: min {fmt(lo)} max {fmt(hi)}")
    print(f"warnings: {len(obj.warnings)}")
    for w in obj.warnings:
        print(f"  - {w}")
    return 0


def cmd_generate(args) -> int:
    if args.source == "infinigen":
        return _generate_infinigen(args)
    from artgen.assets import builtin_specs, generate, load_spec
    specs = [load_spec(p) for p in args.specs] if args.specs else builtin_specs()
    for spec in specs:
        for k in range(args.count):
            folder = generate(spec, args.seed + k, args.out, texture_size=args.texture_size)
            print(folder)
    return 0


def _generate_infinigen(args) -> int:
    """Infinigen-Sim objects of the named factories (SPECS) in parallel subprocesses;
    a factory that fails is reported and the others go on (exit 1 if any failed)."""
    from artgen.assets import infinigen
    for name in args.specs:
        infinigen.check_factory(name)
    for seed in (args.seed, args.seed + args.count - 1):
        infinigen.check_seed(seed)
    made = infinigen.generate_many(
        [(f, args.seed + k) for f in (args.specs or list(infinigen.FACTORIES))
         for k in range(args.count)], args.out, infinigen.find_python(args.timeout),
        args.timeout, args.workers)
    for g in made:
        print(f"failed: {g.error}" if g.error else f"{g.folder} ({g.seconds:.0f} s)")
    return 1 if any(g.error for g in made) else 0


def cmd_census(args) -> int:
    """What a recipe would make of every object under a dataset root."""
    from artgen.builder import load_recipe
    from artgen.builder.census import run_census
    from artgen.qa.census_report import census_table
    from artgen.builder.recipe import Recipe
    if args.recipe:
        recipe = load_recipe(args.recipe, data_root=args.root)
    else:
        recipe = Recipe(name="census")
        recipe.objects.source, recipe.objects.data_root = "partnet", args.root
    with writing(args.out):
        census = run_census(args.root, recipe, args.out, args.workers, not args.no_plan,
                            progress=not args.no_progress,
                            passes=args.object_passes or None)
    if args.json:
        print(json.dumps(census.record(), indent=1))
    else:
        print(census_table(census))
    if args.out:
        print(f"\nwrote census.json, census.txt and index.html to {args.out}")
    return 0


def variant_row(v) -> dict:
    j = v.object.joints[v.joint]
    swapped = sum(1 for t in v.textures.values() if t is not None)
    return {"key": v.key, "type": j.type, "scale": fmt(v.scale, 2),
            "range": f"[{j.lower:.3g}, {j.upper:.3g}]", "axis": fmt(j.axis, 2),
            "textures": f"{swapped}/{len(v.textures)}",
            "moves": len(v.object.moved_links(v.joint))}


_VARIANT_COLUMNS = [("key", "variant"), ("type", "type"), ("scale", "scale xyz"),
                    ("range", "range (normalized)"), ("axis", "axis"),
                    ("textures", "swapped"), ("moves", "links moved")]


def cmd_variants(args) -> int:
    from artgen.assets import TextureBank, load
    from artgen.augment import AugmentConfig, make_variant
    obj = load(args.path)
    joints = [args.joint] if args.joint else [j.name for j in obj.movable_joints()
                                              if j.limited]
    bank = TextureBank.from_spec(args.textures, args.seed)
    config = AugmentConfig(scale_range=tuple(args.scale_range))
    rows, records = [], []
    for joint in joints:
        for i in range(args.count):
            v = make_variant(obj, joint, i, args.seed, config, bank)
            rows.append(variant_row(v))
            records.append(v.record())
    print_table(rows, _VARIANT_COLUMNS)
    if args.out:
        Path(args.out).write_text("".join(json.dumps(r) + "\n" for r in records))
    return 0


def cmd_render(args) -> int:
    """Render one variant of one joint into a view folder, with a contact sheet."""
    from artgen.assets import TextureBank, load
    from artgen.augment import AugmentConfig, make_variant
    from artgen.pictures import contact_sheet
    from artgen.render import get_renderer, plan_views, write_viewset
    from artgen.render.plan import CameraConfig, PlanConfig
    out = Path(args.out)
    if out.exists() and not args.overwrite:
        raise FileExistsError(f"{out} exists (use --overwrite to replace it)")
    obj = load(args.path)
    joint = args.joint or next((j.name for j in obj.movable_joints() if j.limited), None)
    if joint is None:
        raise UsageError(f"{args.path}: no limited movable joint to target")
    variant = make_variant(obj, joint, args.variant, args.seed,
                           AugmentConfig(augment=not args.no_augment),
                           TextureBank.from_spec(args.textures, args.seed))
    ranges = {name: tuple(getattr(args, name)) for name in
              ("distance", "elevation_deg", "azimuth_deg", "fov_deg")
              if getattr(args, name) is not None}
    plan_cfg = PlanConfig(mode=args.mode, views=args.views, states=tuple(args.states),
                          camera=CameraConfig(width=args.size, height=args.size, **ranges))
    t0 = time.perf_counter()
    settings = dict(args.set)
    if args.hdri:
        settings.setdefault("lighting", {})["hdri_dir"] = args.hdri
    with get_renderer(args.backend, **settings) as renderer:
        # a renderer that measures plans with the scene it then draws (one upload)
        plan = plan_views(variant, plan_cfg, renderer)
        t1 = time.perf_counter()
        views = renderer.render(variant, plan)
    t2 = time.perf_counter()
    write_viewset(views, out, links=args.links, overwrite=args.overwrite)
    contact_sheet(views).save(out / "sheet.png")
    print(f"{variant.key}: {len(views)} views {args.size}x{args.size} on {args.backend} "
          f"in {t2 - t1:.1f}s ({(t2 - t1) / len(views):.3f} s/view; plan {t1 - t0:.1f}s)")
    print(f"wrote {out} (contact sheet: {out / 'sheet.png'})")
    return 0


TEXTURES_HELP = "procedural | none | dataset:ROOT | a folder of images"


def add_parsers(sub) -> None:
    assets = sub.add_parser("assets", help="load, inspect and generate articulated objects")
    asub = assets.add_subparsers(dest="assets_command", metavar="ACTION", required=True)
    p = asub.add_parser("inspect", help="print an object's joint table, counts and warnings")
    p.add_argument("path", help="a PartNet-Mobility object folder, or a spec .toml")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.set_defaults(func=cmd_inspect)
    p = asub.add_parser("census", help="what a recipe makes of every object under a "
                        "dataset root: loads/repaired/fatal, joints, plannable targets")
    p.add_argument("root", help="a PartNet-Mobility root (one folder per object)")
    p.add_argument("--recipe", help="the recipe whose targets and cameras are checked "
                   "(default: the recipe defaults)")
    p.add_argument("--out", type=folder, help="write census.json, census.txt and "
                   "index.html here (and resume from its census.jsonl)")
    p.add_argument("--workers", type=whole(1, 1024), default=os.cpu_count() or 1,
                   help="worker processes (1..1024; default: one per core)")
    p.add_argument("--no-plan", action="store_true", help="skip the plan of every target "
                   "joint (only load and count)")
    p.add_argument("--object-passes", type=whole(0), default=OBJECT_PASSES,
                   help="label passes of plan checks per object before its other target "
                   "joints are listed as unchecked: a bound in work, the same on any "
                   "machine (0: check them all; default %(default)s)")
    p.add_argument("--json", action="store_true")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=cmd_census)
    p = asub.add_parser("generate", help="write procedural objects from specs, or "
                        "Infinigen-Sim's (--source infinigen)")
    p.add_argument("specs", nargs="*", help="spec files (default: the built-in ones); with "
                   "--source infinigen, factory names (default: all)")
    p.add_argument("--source", choices=["procedural", "infinigen"], default="procedural")
    p.add_argument("--workers", type=whole(1, 256), default=os.cpu_count() or 1,
                   help="--source infinigen: generators at once (default: one per core)")
    p.add_argument("--timeout", type=seconds, default=INFINIGEN_TIMEOUT_S,
                   help="--source infinigen: seconds one object may take "
                   "(default %(default)g)")
    p.add_argument("--out", type=folder, required=True, help="output folder")
    p.add_argument("--seed", type=whole(0, 2**63 - 1), default=0)
    p.add_argument("--count", type=whole(1, 10_000), default=1,
                   help="objects per spec, seeds seed.. (1..10000)")
    p.add_argument("--texture-size", type=whole(8, 8192), default=256,
                   help="texture images, pixels per side (8..8192)")
    p.set_defaults(func=cmd_generate)

    p = sub.add_parser("variants", help="draw augmented variants of an object's joints")
    p.add_argument("path", help="an object folder, or a spec .toml")
    p.add_argument("--joint", help="target joint (default: every limited movable joint)")
    p.add_argument("--count", type=whole(1, 100_000), default=8,
                   help="variants per joint (1..100000)")
    p.add_argument("--seed", type=whole(0, 2**63 - 1), default=0)
    p.add_argument("--scale-range", type=float, nargs=2, default=(0.5, 2.0))
    p.add_argument("--textures", default="procedural", help=TEXTURES_HELP)
    p.add_argument("--out", help="write the variant records here (JSON lines)")
    p.set_defaults(func=cmd_variants)

    p = sub.add_parser("render", help="render one variant into a view folder, for inspection")
    p.add_argument("path", help="an object folder, or a spec .toml")
    p.add_argument("--joint", help="target joint (default: the first limited movable one)")
    p.add_argument("--backend", default="pyrender", help="pyrender | cycles | sapien")
    p.add_argument("--views", type=whole(1, 10_000), default=32,
                   help="cameras, per state when paired (1..10000)")
    p.add_argument("--mode", default="mixed", choices=["mixed", "paired"])
    p.add_argument("--states", type=float, nargs="+", default=[0, 0.25, 0.5, 0.75, 1],
                   help="joint states of a paired plan")
    p.add_argument("--size", type=whole(1, 16384), default=256,
                   help="image width and height (1..16384)")
    for flag, dest, default in (("--distance", "distance", "1.2 2.0"),
                                ("--elevation", "elevation_deg", "-5 60"),
                                ("--azimuth", "azimuth_deg", "-90 90"),
                                ("--fov", "fov_deg", "30 45")):
        p.add_argument(flag, dest=dest, type=float, nargs=2, metavar=("LO", "HI"),
                       help=f"camera range (default {default})")
    p.add_argument("--seed", type=whole(0, 2**63 - 1), default=0)
    p.add_argument("--variant", type=whole(0, 99_999), default=0,
                   help="variant index (0..99999)")
    p.add_argument("--no-augment", action="store_true", help="no scaling or texture swaps")
    p.add_argument("--textures", default="procedural", help=TEXTURES_HELP)
    p.add_argument("--set", type=setting, action="append", default=[], metavar="KEY=VALUE",
                   help="a backend setting, e.g. --set samples=64 (repeatable)")
    p.add_argument("--hdri", metavar="DIR", help="environment maps (.hdr/.exr) to light "
                   "with (cycles)")
    p.add_argument("--links", action="store_true", help="also write the link-id maps")
    p.add_argument("--out", type=folder, required=True, help="output folder (written atomically)")
    p.add_argument("--overwrite", action="store_true")
    p.set_defaults(func=cmd_render)
