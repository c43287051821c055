"""`artgen build` (a dataset from a recipe) and `artgen demo` (the built-in one)."""
from __future__ import annotations

import argparse
import dataclasses
import tempfile

from artgen import resources
from artgen.cli.common import folder, print_table, whole
from artgen.host import MEMORY_SHARE, fits_memory, human_bytes, machine
from artgen.builder.census import OBJECT_SECONDS
from artgen.errors import UsageError
from artgen.shards.folder import BuildFolder


def cmd_build(args) -> int:
    """Build a dataset from a recipe (or, with --dry-run, print what it would do)."""
    from artgen.builder import Build, load_recipe
    recipe = load_recipe(args.recipe, data_root=args.data_root)
    if not args.dry_run and not args.out:
        raise UsageError("build needs --out DIR (or --dry-run)")
    if args.dry_run:
        # generated objects go to a temporary folder removed afterwards; a procedural
        # recipe is planned from one object per spec (seeds only change sizes and
        # looks, not joints) and scaled, so any allowed per_spec answers in seconds
        probe, scale = recipe, 1
        if recipe.objects.source in ("procedural", "static") and recipe.objects.per_spec > 1 \
                and (recipe.objects.source == "procedural" or recipe.objects.specs):
            probe = dataclasses.replace(recipe, objects=dataclasses.replace(
                recipe.objects, per_spec=1))
            scale = recipe.objects.per_spec
        from artgen.builder.estimate import timed_plan
        with tempfile.TemporaryDirectory(prefix="artgen-dry-") as tmp:
            plan, planning_s = timed_plan(probe, tmp)
            return dry_run(recipe, plan, args.workers, scale, args.census,
                           args.object_seconds or None, args.calibrate, planning_s)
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


def dry_run(recipe, plan, workers: int, scale: int = 1, census_dir: str | None = None,
            object_seconds: float | None = None, calibration_jobs: int = 4,
            planning_s: float = 0.0) -> int:
    """Print the objects, joints, variants and a time estimate of a planned build, with
    the census of its objects (which target joints can be planned: each is tried as a
    build's worker would). `scale`: the plan holds one of every `scale` procedural
    objects of each spec; `census_dir`: a census folder (`artgen assets census --out`)
    whose rows are reused when they were made with the same plan settings, and where
    new rows are kept; `object_seconds` bounds each object's census (the joints left
    unchecked are estimated from the checked ones); `calibration_jobs`: jobs measured
    for the time and bytes; `planning_s`: the CPU seconds `plan` took
    (`artgen.builder.estimate`)."""
    from artgen.builder.estimate import Expected, censused, expect, forecast
    from artgen.builder.jobs import check_variant_count
    info = plan.summary()
    check_variant_count(len(plan.jobs) * scale, recipe)
    need, fits = recipe.plan.variant_bytes, fits_memory(recipe.plan.variant_bytes)
    if fits and (checked := censused(plan)):
        print(f"census of {len(checked)} objects with this recipe's plan settings"
              + (f" (rows of {census_dir} are reused, new ones kept there)" if census_dir
                 else "; pass --census DIR to keep it for the next dry run of these "
                      "settings"), flush=True)
    census, expected = expect(plan, workers, census_dir, object_seconds, progress=True) \
        if fits else (None, Expected.of(plan.jobs))
    if census is not None:
        if recipe.objects.source == "partnet":
            from artgen.builder.census import format_table
            print(format_table(census))
        print("\n" + expected.counts.sentence())
    if recipe.objects.source != "partnet":
        rows = [{"name": o.name, "category": o.category or "-", "split": o.split,
                 "joints": ",".join(o.joints) or "-", "note": (o.error or o.note)[:60]}
                for o in plan.objects]
        print_table(rows, [("name", "object"), ("category", "category"), ("split", "split"),
                           ("joints", "target joints"), ("note", "problem")])
    views_per = recipe.plan.total_views
    split_variants = {k: scale * expected.variants([j for j in plan.jobs if j.split == k])
                      for k in info["variants_per_split"]}
    variants = sum(split_variants.values())
    if scale > 1:
        print(f"\n(planned from 1 object of each spec; the recipe makes {scale} of each, "
              "so the counts below are scaled; splits are then drawn over all of them)")
    print(f"\n{info['objects'] * scale} objects ({info['unusable_objects'] * scale} "
          f"unusable), {info['joints'] * scale} target joints, about {variants:.0f} variants "
          f"({', '.join(f'{k} {v:.0f}' for k, v in split_variants.items())}), "
          f"{variants * views_per:.0f} views of {recipe.plan.camera.width}x"
          f"{recipe.plan.camera.height} on {recipe.render.backend}")
    _print_dominant(plan, expected.weight, views_per)
    print(f"memory: a worker holds about {human_bytes(need)} per variant while it renders, "
          f"so it needs {human_bytes(need / MEMORY_SHARE)} or more; this machine "
          f"({machine()}) {'has that' if fits else 'has not'}")
    if expected.measurable and not fits:
        print("no census and no calibration: this machine cannot render the recipe; run "
              "the dry run on a machine like the farm's workers")
        return 0
    if not expected.measurable:
        return 0
    cal, est = forecast(plan, expected, workers, scale, planning_s, calibration_jobs)
    for key, why in cal.skipped:
        print(f"calibration skipped {key}: {why}")
    if est is None:
        print("no calibration: no job of the recipe could be rendered here (see above)")
        return 0
    category = {o.name: o.category or "-" for o in plan.objects}
    names = ", ".join(f"{m.object} ({category.get(m.object, '-')})" for m in cal.measured)
    print(f"calibration: {len(cal.measured)} jobs measured ({names}), each with its "
          f"{views_per} views on {recipe.render.backend}; per view "
          f"{cal.view_s.text(1e3)} ms and {cal.bytes_per_view.text(1e-3)} kB "
          f"(mean, and the lowest-highest job); a worker starts in {cal.startup_s:.1f} s")
    print(f"this machine ({machine()}): about {est.minutes(workers).text(fmt='.1f')} min "
          f"with {workers} worker(s), {est.shards:.0f} shards, "
          f"{est.bytes.text(show=human_bytes)}")
    print(f"for a farm: {est.views:.0f} views, {human_bytes(est.bytes.mean)}, about "
          f"{est.core_hours.text()} CPU core-hours on {recipe.render.backend} "
          + ("(GPU-hours: measure on a GPU machine with benchmarks/gpu.sh)"
             if recipe.render.backend != "sapien" else "(a Vulkan GPU renders it)"))
    return 0


def _print_dominant(plan, weight: dict[str, float], views_per: int, top: int = 3) -> None:
    """The objects whose target joints take the largest shares of the views."""
    by_object: dict[str, float] = {}
    joints: dict[str, set] = {}
    for j in plan.jobs:
        by_object[j.object] = by_object.get(j.object, 0.0) + weight[j.key]
        joints.setdefault(j.object, set()).add(j.joint)
    total = sum(by_object.values())
    if not total or len(by_object) < 2:
        return
    category = {o.name: o.category or "-" for o in plan.objects}
    largest = sorted(by_object, key=lambda o: (-by_object[o], o))[:top]
    print("largest shares of the views: " + ", ".join(
        f"{o} ({category.get(o, '-')}, {len(joints[o])} target joints) "
        f"{by_object[o] / total:.0%}" for o in largest)
        + " (joints.max_per_object caps target joints per object)")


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
    p.add_argument("--object-seconds", type=whole(0), default=int(OBJECT_SECONDS),
                   help="--dry-run of a partnet recipe: seconds of census plan checks per "
                   "object (0: no bound; default %(default)s)")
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
