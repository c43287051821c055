"""`artgen build` (a dataset from a recipe) and `artgen demo` (the built-in one)."""
from __future__ import annotations

import argparse

from artgen import resources
from artgen.cli.common import folder, whole
from artgen.builder.census import OBJECT_PASSES
from artgen.errors import UsageError
from artgen.shards.folder import BuildFolder


def cmd_build(args) -> int:
    """Build a dataset from a recipe (or, with --dry-run, print what it would do)."""
    from artgen.builder import Build, load_recipe
    recipe = load_recipe(args.recipe, data_root=args.data_root)
    if not args.dry_run and not args.out:
        raise UsageError("build needs --out DIR (or --dry-run)")
    if args.dry_run:
        from artgen.builder.dry_run import dry_run
        print(dry_run(recipe, args.workers, args.census, args.object_passes or None,
                      args.calibrate).report())
        return 0
    summary = Build(recipe, args.out).run(args.workers, args.executor, args.ray_address,
                                          progress=not args.no_progress, qa=args.qa,
                                          allow_nonempty=args.allow_nonempty)
    print(summary.line())
    if summary.failures:
        print(f"failures are listed in {summary.out.rstrip('/')}/{BuildFolder.FAILURES}")
    return 1 if summary.qa_failing else 0


def ray_address(text: str) -> str:
    """An argparse type: ``auto``, ``HOST:PORT`` or ``ray://HOST:PORT`` (port 1..65535)."""
    if text == "auto":
        return text
    host, _, port = text.removeprefix("ray://").rpartition(":")
    if not host or not port.isdigit() or not 1 <= int(port) <= 65535:
        raise argparse.ArgumentTypeError(f"'{text}': expected auto, HOST:PORT or "
                                         "ray://HOST:PORT with a port in 1..65535")
    return text


def cmd_demo(args) -> int:
    """Build the demo recipe (built-in procedural objects) and draw an overview of it."""
    from artgen.builder import Build, load_recipe
    from artgen.shards.folder import BuildFolder
    from artgen.pictures import members_picture, overview
    from artgen.render import ViewSet
    recipe = load_recipe(args.recipe or resources.folder("asset_specs") / "demo.toml")
    summary = Build(recipe, args.out).run(args.workers, progress=not args.no_progress)
    folder = BuildFolder(args.out)
    samples = [ViewSet.from_members(members) for _, members in folder.samples()] \
        if summary.samples else []
    if samples:
        overview(samples).save(folder.path / "overview.png")
        first = samples[0]               # its first view and the one furthest open
        opened = max(range(len(first)), key=first.q)
        members_picture(first, (0, opened)).save(folder.path / "sample.png")
    print(summary.line())
    print(f"shards, manifest.json and index.jsonl in {folder.path}; one tile per sample in "
          f"{folder.path / 'overview.png'}, one sample's members in "
          f"{folder.path / 'sample.png'}")
    return 0


def add_parsers(sub) -> None:
    p = sub.add_parser("build", help="build a dataset (shards, manifest) from a recipe")
    p.add_argument("recipe", help="a recipe .toml (see asset_specs/demo.toml)")
    p.add_argument("--out", help="output folder or storage URL "
                   "(s3://bucket/path, gs://, az://; see docs/building.md); a rerun "
                   "resumes it")
    p.add_argument("--workers", type=whole(1, 1024), default=1,
                   help="worker processes / Ray tasks (1..1024)")
    p.add_argument("--executor", default="local", choices=["local", "ray"])
    p.add_argument("--ray-address", type=ray_address, help="join this Ray cluster: auto, "
                   "HOST:PORT or ray://HOST:PORT (default: start a local one)")
    p.add_argument("--data-root", help="PartNet-Mobility root (overrides the recipe's)")
    p.add_argument("--allow-nonempty", action="store_true",
                   help="build into a folder that already holds other files (left alone)")
    p.add_argument("--census", type=folder, metavar="DIR",
                   help="--dry-run of a partnet recipe: reuse (and keep) the census rows "
                   "in DIR made with the same plan settings")
    p.add_argument("--object-passes", type=whole(0), default=OBJECT_PASSES,
                   help="--dry-run of a partnet recipe: label passes of census plan checks "
                   "per object (0: no bound; default %(default)s)")
    p.add_argument("--calibrate", type=whole(1, 64), default=4, metavar="N",
                   help="--dry-run: jobs rendered to measure time and bytes, drawn across "
                   "objects and categories (default %(default)s)")
    p.add_argument("--dry-run", action="store_true",
                   help="print objects, joints, variants and a time estimate; write nothing")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--qa", action="store_true",
                   help="check each shard as it completes (results in qa/shards/)")
    p.set_defaults(func=cmd_build)

    p = sub.add_parser("demo", help="the main job on the built-in procedural objects: "
                       "build asset_specs/demo.toml")
    p.add_argument("--out", type=folder, default="out/demo")
    p.add_argument("--recipe", help=argparse.SUPPRESS)
    p.add_argument("--workers", type=whole(1, 1024), default=2,
                   help="worker processes (1..1024)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_demo)
