"""From a recipe to the build's job list: objects, target joints, variants, splits, shards.

The job list depends only on the recipe (and the objects it finds), never on the
executor, so every executor produces the same keys. Splits are by object: held-out
categories go to ``heldout``; of the rest, in the order of a seeded hash of their ids,
``round(test_share * n)`` objects go to ``test`` (at least one in each split when 0 <
share < 1 and there are two or more objects; all of them at share 1, for an
evaluation-only build), the next ``round(val_share * n)`` of the others to ``val`` (a
validation split for monitoring and choices; none by default) and the rest to
``train``. Adding a val share never moves an object into or out of ``test``. Within a split, jobs are
sorted by key and cut into shards of ``samples_per_shard``.
"""
from __future__ import annotations

import zlib
from collections import Counter
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from artgen.assets.partnet_folder import PartNetFolder
from artgen.builder.recipe import Recipe
from artgen.contract import name_problem, sample_key, shard_name
from artgen.errors import SpecError, storage_error
from artgen.shards.records import SPLITS

MAX_VARIANTS = 5_000_000     # jobs one build plans (each is held in memory)


@dataclass
class ObjectEntry:
    name: str
    folder: str
    category: str
    split: str = "train"
    joints: list[str] = field(default_factory=list)
    error: str = ""                     # why it cannot be used (recorded as a failure)
    note: str = ""                      # why it has no target joint (it makes no sample)


@dataclass
class Job:
    key: str
    object: str
    folder: str
    joint: str
    index: int
    split: str
    shard: str = ""
    source: str = ""                    # provenance that does not depend on paths
    generated: bool = False             # its folder is the build's own (objects/NAME)


@dataclass
class BuildPlan:
    recipe: Recipe
    objects: list[ObjectEntry]
    jobs: list[Job]
    shards: dict[str, list[Job]]

    def summary(self) -> dict:
        per_split = {s: sum(1 for j in self.jobs if j.split == s) for s in SPLITS}
        return {"objects": len(self.objects),
                "unusable_objects": sum(1 for o in self.objects if o.error),
                "joints": sum(len(o.joints) for o in self.objects),
                "variants": len(self.jobs), "views": len(self.jobs) * self.recipe.plan.total_views,
                "shards": len(self.shards), "variants_per_split": per_split}

    def record(self) -> dict:
        return {"objects": [asdict(o) for o in self.objects]}


def _procedural_objects(recipe: Recipe, out: Path) -> list[tuple[str, Path]]:
    from artgen.assets import builtin_specs, generate, load_spec
    from artgen.assets.specs import builtin_spec_dir
    names = recipe.objects.specs
    if names:
        specs = []
        for name in names:
            p = Path(name)
            if p.suffix != ".toml":
                p = builtin_spec_dir() / f"{name}.toml"
            if not p.is_file():
                raise SpecError(recipe.path, "objects.specs", f"no spec '{name}' ({p})")
            specs.append(load_spec(p))
    else:
        specs = builtin_specs()
    by_name: dict[str, str] = {}
    for spec in specs:                # two specs of one name would write one folder
        if spec.name in by_name and by_name[spec.name] != spec.path:
            raise SpecError(recipe.path, "objects.specs", f"two specs are named "
                            f"'{spec.name}' ({by_name[spec.name]} and {spec.path}): their "
                            "objects would overwrite each other; rename one")
        by_name[spec.name] = spec.path
    folders = []
    for spec in specs:
        for k in range(recipe.objects.per_spec):
            folder = generate(spec, recipe.seed + k, out / "objects")
            folders.append((folder.name, folder))
    return folders


def _infinigen_objects(recipe: Recipe, out: Path
                       ) -> tuple[list[tuple[str, Path]], dict[str, str]]:
    """Infinigen-Sim objects of the listed factories (all when none), `per_spec` seeds
    each, generated into ``out/objects`` (each kept once made: reruns resume);
    (name, folder) of each, and the error of each that failed to generate."""
    from artgen.assets import infinigen
    o = recipe.objects
    if recipe.seed + o.per_spec - 1 > infinigen.MAX_SEED:
        raise SpecError(recipe.path, "seed", f"{recipe.seed}: Infinigen takes seeds up to "
                        f"{infinigen.MAX_SEED}, and this recipe asks for seeds up to "
                        f"{recipe.seed + o.per_spec - 1}")
    python = infinigen.find_python(o.timeout_s)   # no environment: the build cannot start
    made = infinigen.generate_many(
        [(f, recipe.seed + k) for f in (o.factories or list(infinigen.FACTORIES))
         for k in range(o.per_spec)], out / "objects", python, o.timeout_s)
    names = [infinigen.object_name(g.factory, g.seed) for g in made]
    return ([(name, out / "objects" / name) for name in names],
            {name: g.error for name, g in zip(names, made) if g.error})


def _static_objects(recipe: Recipe, out: Path) -> list[tuple[str, Path]]:
    """Mesh files under the data root, or the listed procedural specs' objects, frozen."""
    from artgen.assets.static import MESH_SUFFIXES
    if recipe.objects.specs:
        return _procedural_objects(recipe, out)
    root = Path(recipe.objects.data_root)
    if not root.is_dir():
        raise SpecError(recipe.path, "objects.data_root", f"{root} is not a folder")
    files = [root / i for i in recipe.objects.ids] if recipe.objects.ids else sorted(
        p for p in root.rglob("*") if p.suffix.lower() in MESH_SUFFIXES)
    return [(static_name(p, root), p) for p in files]


def static_name(path: Path, root: Path) -> str:
    """A mesh file's object name: its path under the data root without the suffix,
    '/' and '.' made '_' (``sub1/box.obj`` -> ``sub1_box``), so files of one name in
    different folders stay apart."""
    try:
        rel = path.relative_to(root)
    except ValueError:
        rel = Path(path.name)
    return "_".join(rel.with_suffix("").parts).replace(".", "_")


def _unique(found: list[tuple[str, Path]], recipe: Recipe) -> list[tuple[str, Path]]:
    """The objects found, each once; two sources that would make one object name (two
    mesh files, two ids) are an error before anything renders, instead of one
    overwriting the other."""
    seen: dict[str, Path] = {}
    for name, source in found:
        if name in seen and Path(seen[name]) != Path(source):
            raise SpecError(recipe.path, "objects", f"two objects would be named '{name}' "
                            f"({seen[name]} and {source}): rename one")
        seen[name] = source
    return list(seen.items())


def load_entry(folder: str | Path, recipe: Recipe):
    """The object of a plan entry: a PartNet-format folder or a static mesh file."""
    from artgen.assets import load
    return load(folder, continuous_range=tuple(np.radians(recipe.joints.continuous_range_deg)),
                face_budget=recipe.objects.face_budget,
                static=recipe.objects.source == "static")


def plan_entry(folder: str | Path, recipe: Recipe):
    """What planning needs of an object, its category and joints: read from its URDF and
    meta.json without a mesh (a static mesh file is loaded); the workers load it whole."""
    from artgen.assets.partnet import read_articulation
    if recipe.objects.source == "static":
        return load_entry(folder, recipe)
    return read_articulation(
        folder, continuous_range=tuple(np.radians(recipe.joints.continuous_range_deg)))


def _partnet_objects(recipe: Recipe) -> list[tuple[str, Path]]:
    root = Path(recipe.objects.data_root)
    if not root.is_dir():
        raise SpecError(recipe.path, "objects.data_root", f"{root} is not a folder")
    if recipe.objects.ids:
        return [(str(i), root / str(i)) for i in recipe.objects.ids]
    return [(f.path.name, f.path) for f in PartNetFolder.under(root)]


def provenance(obj, name: str, kind: str) -> str:
    """Where a sample's object came from, as its meta.json records it: a PartNet-format
    folder made by a generator says so in its own meta.json (``infinigen:door:0``,
    ``artgen-procedural:oven-0``), which keeps a root that mixes sources honest."""
    made = str(obj.meta.get("meta", {}).get("source", "")) if kind == "partnet-mobility:" \
        else ""
    if not made:
        return kind + name
    return made if ":" in made else f"{made}:{name}"


def target_joints(obj, recipe: Recipe) -> list[str]:
    """The joints of `obj` a recipe targets: of its types, limited (or continuous); at
    most `joints.max_per_object` of them, drawn from the recipe's seed and the object's
    name (so the same ones every run), in the object's order."""
    types = set(recipe.joints.types)
    names = [j.name for j in obj.movable_joints()
             if j.type in types and (j.limited or j.type == "continuous")]
    cap = recipe.joints.max_per_object
    if 0 < cap < len(names):
        rng = np.random.default_rng([recipe.seed, zlib.crc32(obj.name.encode())])
        kept = set(rng.choice(len(names), cap, replace=False).tolist())
        names = [n for i, n in enumerate(names) if i in kept]
    return names


def untargeted(obj, recipe: Recipe) -> str:
    """Why `obj` has no joint the recipe targets ("" when it has some)."""
    if target_joints(obj, recipe):
        return ""
    movable = obj.movable_joints()
    if not movable:
        return "no movable joint"
    types = sorted(set(recipe.joints.types))
    if not any(j.type in types for j in movable):
        kinds = Counter(j.type for j in movable)
        return (f"no {' or '.join(types)} joint (it has "
                + ", ".join(f"{n} {t}" for t, n in sorted(kinds.items())) + ")")
    return "its joints of the recipe's types have no limits"


def _split(entries: list[ObjectEntry], recipe: Recipe) -> None:
    held = set(recipe.split.held_out_categories)
    rest = []
    for e in entries:
        if e.category in held:
            e.split = "heldout"
        else:
            rest.append(e)
    n, share = len(rest), recipe.split
    k = int(round(share.test_share * n))
    if 0 < share.test_share < 1 and n >= 2:     # both splits get an object
        k = min(max(k, 1), n - 1)
    v = 0
    if share.val_share > 0:           # one at least, and train keeps one unless no share is left
        left = n - k - (share.test_share + share.val_share < 1)
        v = max(0, min(max(int(round(share.val_share * n)), 1), left))
    order = sorted(rest, key=lambda e: (zlib.crc32(f"{recipe.seed}:{e.name}".encode()), e.name))
    for e in order[:k]:
        e.split = "test"
    for e in order[k:k + v]:
        e.split = "val"


def _check_size(entries: list[ObjectEntry], recipe: Recipe) -> None:
    """Refuse a build too large to plan (every variant is a job held in memory)."""
    check_variant_count(sum(len(e.joints) for e in entries if not e.error)
                        * recipe.variants.per_joint, recipe)


def check_variant_count(n: int, recipe: Recipe) -> None:
    """A SpecError when `n` variants are more than one build plans."""
    from artgen.host import human_bytes
    if n > MAX_VARIANTS:
        c, views = recipe.plan.camera, n * recipe.plan.total_views
        raise SpecError(recipe.path, "variants.per_joint", f"{n:.3g} variants ({views:.3g} "
                        f"views of {c.width}x{c.height}, about {human_bytes(views * c.width * c.height)}"
                        f" of shards) are more than one build plans ({MAX_VARIANTS:.0e}); "
                        "split the dataset into several recipes")


def plan_build(recipe: Recipe, out: str | Path) -> BuildPlan:
    """Find the objects, their target joints and the jobs; procedural objects are
    generated into ``out/objects`` (deterministically, so a rerun finds the same)."""
    from artgen.variant import STATIC
    out = Path(out)
    static = recipe.objects.source == "static"
    failed: dict[str, str] = {}
    if recipe.objects.source == "procedural":
        found = _procedural_objects(recipe, out)
    elif recipe.objects.source == "infinigen":
        found, failed = _infinigen_objects(recipe, out)
    elif static:
        found = _static_objects(recipe, out)
    else:
        found = _partnet_objects(recipe)
    found = _unique(found, recipe)
    kind = {"procedural": "procedural:objects/", "partnet": "partnet-mobility:",
            "infinigen": "infinigen:objects/",
            "static": "static:objects/" if recipe.objects.specs else "static:"}[
        recipe.objects.source]
    entries, origins = [], {}
    for name, folder in found:
        problem = name_problem(name)
        if name in failed:
            entries.append(ObjectEntry(name, str(folder), "", error=failed[name]))
            continue
        if problem:
            entries.append(ObjectEntry(name, str(folder), "",
                                       error=f"object name '{name}' {problem}"))
            continue
        try:
            obj = plan_entry(folder, recipe)
        except Exception as exc:            # a broken object is recorded, the build goes on
            if storage_error(exc, out):
                raise storage_error(exc, out) from exc
            entries.append(ObjectEntry(name, str(folder), "", error=str(exc)))
            continue
        cats = recipe.objects.categories
        if (cats and obj.category not in cats) or obj.category in \
                recipe.objects.exclude_categories:
            continue
        joints = [STATIC] if static else target_joints(obj, recipe)
        bad = next((j for j in joints if name_problem(j)), None)
        origins[name] = provenance(obj, name, kind)
        entries.append(ObjectEntry(name, str(folder), obj.category, joints=joints,
                                   error=f"joint name '{bad}' {name_problem(bad)}: it "
                                   "cannot make a sample key" if bad else "",
                                   note="" if joints else untargeted(obj, recipe)))
    _check_size(entries, recipe)
    _split([e for e in entries if not e.error], recipe)
    own = (out / "objects").resolve()
    jobs = [Job(key=sample_key(e.name, joint, i), object=e.name, folder=e.folder, joint=joint,
                index=i, split=e.split, source=origins[e.name],
                generated=Path(e.folder).resolve().parent == own)
            for e in entries if not e.error for joint in e.joints
            for i in range(recipe.variants.per_joint)]
    shards: dict[str, list[Job]] = {}
    size = recipe.shards.samples_per_shard
    for split in SPLITS:
        group = sorted((j for j in jobs if j.split == split), key=lambda j: j.key)
        for s in range(0, len(group), size):
            name = shard_name(split, s // size)
            for j in group[s:s + size]:
                j.shard = name
            shards[name] = group[s:s + size]
    return BuildPlan(recipe, entries, jobs, shards)
