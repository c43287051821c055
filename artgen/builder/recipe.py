"""Dataset recipes: TOML files that say what a build renders, validated field by field.

A recipe has a name and a seed and these tables (every field optional, defaults below):
``[objects]`` where objects come from, ``[joints]`` which are targets, ``[variants]``
augmentation, ``[plan]`` and ``[plan.camera]`` the view plan, ``[render]`` the backend
and its settings, ``[split]`` the split rule, ``[shards]`` the shard size. Unknown
fields, wrong types and impossible values are SpecErrors naming the file and the field.
See docs/building.md for every field.
"""
from __future__ import annotations

import copy
import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath, PureWindowsPath

from artgen.assets.infinigen import FACTORIES
from artgen.assets.infinigen import TIMEOUT_S as INFINIGEN_TIMEOUT_S
from artgen.augment import AugmentConfig
from artgen.errors import ArtgenError, DataError, SpecError
from artgen.variant import OTHERS
from artgen.render.plan import PlanConfig, PlanError
from artgen.tomlconfig import parse_table, read_toml

SOURCES = ("procedural", "partnet", "static", "infinigen")
JOINT_TYPES = ("revolute", "prismatic", "continuous")
MAX_PER_JOINT = 100_000      # variants of one joint
MAX_PER_SPEC = 10_000        # procedural objects of one spec
MAX_PER_SHARD = 100_000
MIN_FACE_BUDGET, MAX_FACE_BUDGET = 100, 50_000_000
MAX_SCALE = 100.0            # per-axis augmentation factor
MIN_TEXTURE, MAX_TEXTURE = 8, 8192     # texture images drawn for swaps, pixels per side
MAX_TIMEOUT_S = 7 * 24 * 3600.0
MAX_RETRIES = 100
TEXTURE_KINDS = ("procedural", "none", "dataset")
MAX_SEED = 2**63 - 1


@dataclass
class ObjectsConfig:
    source: str = "procedural"        # procedural | partnet | static (meshes, no joints)
                                      # | infinigen (Infinigen-Sim, in its own environment)
    specs: list = field(default_factory=list)      # procedural: names or .toml paths; [] = all
                                      # static: these procedural objects, frozen at rest
    factories: list = field(default_factory=list)  # infinigen: factory names; [] = all
    per_spec: int = 1                 # procedural/infinigen: objects per spec or factory
                                      # (seeds seed..seed+per_spec-1)
    timeout_s: float = INFINIGEN_TIMEOUT_S   # infinigen: one object's generation, then
                                             # it is that object's failure
    data_root: str = ""               # partnet: the dataset root; static: a mesh folder
    ids: list = field(default_factory=list)        # partnet: ids; static: file names
    face_budget: int = 500_000        # static: meshes above it are decimated
    categories: list = field(default_factory=list)  # keep only these ([] = all)
    exclude_categories: list = field(default_factory=list)


@dataclass
class JointsConfig:
    types: list = field(default_factory=lambda: ["revolute", "prismatic"])
    continuous_range_deg: tuple = (0.0, 360.0)   # used when "continuous" is in types
    others: str = "rest"              # the non-target joints: rest | random | reveal
    max_per_object: int = 0           # at most this many target joints of one object,
                                      # drawn from the seed (0: every one)


@dataclass
class VariantsConfig:
    per_joint: int = 8
    augment: bool = True
    scale_range: tuple = (0.5, 2.0)
    texture_swap_prob: float = 0.5
    texture_size: int = 256
    textures: str = "procedural"      # procedural | none | dataset | a folder of images

    def augment_config(self) -> AugmentConfig:
        return AugmentConfig(tuple(self.scale_range), self.texture_swap_prob,
                             self.texture_size, self.augment)


@dataclass
class RenderConfig:
    backend: str = "pyrender"
    settings: dict = field(default_factory=dict)
    links: bool = False               # also store the link-id maps
    timeout_s: float = 600.0          # per variant; a render past it is killed and retried
    retries: int = 1                  # further attempts after a timeout or a crash


@dataclass
class SplitConfig:
    test_share: float = 0.2           # share of objects (not views) in "test"
    val_share: float = 0.0            # share in "val": for monitoring and choices
    held_out_categories: list = field(default_factory=list)   # whole categories -> "heldout"


@dataclass
class ShardConfig:
    samples_per_shard: int = 16


@dataclass
class Recipe:
    name: str = "recipe"
    seed: int = 0
    objects: ObjectsConfig = field(default_factory=ObjectsConfig)
    joints: JointsConfig = field(default_factory=JointsConfig)
    variants: VariantsConfig = field(default_factory=VariantsConfig)
    plan: PlanConfig = field(default_factory=PlanConfig)
    render: RenderConfig = field(default_factory=RenderConfig)
    split: SplitConfig = field(default_factory=SplitConfig)
    shards: ShardConfig = field(default_factory=ShardConfig)
    path: str = ""

    def record(self) -> dict:
        out = dataclasses.asdict(self)
        out.pop("path")
        return out


def _id_problem(i, source: str) -> str | None:
    """Why an entry of ``objects.ids`` cannot name an object under the data root."""
    if not isinstance(i, (str, int)) or isinstance(i, bool) or str(i) == "":
        return "is not an id (a folder or file name under data_root)"
    parts = PurePosixPath(str(i)).parts
    if str(i).startswith(("/", "\\")) or PureWindowsPath(str(i)).is_absolute():
        return "is an absolute path; ids are names under data_root"
    if ".." in parts or "\\" in str(i):
        return "climbs out of data_root; ids are names under data_root"
    if source == "partnet" and len(parts) != 1:
        return "is a path; a PartNet-Mobility id is a folder name under data_root"
    return None


def _check(path: str, r: Recipe) -> None:
    def bad(name, problem):
        raise SpecError(path, name, problem)
    if not 0 <= r.seed <= MAX_SEED:
        bad("seed", f"{r.seed}: must lie in [0, 2**63)")
    o = r.objects
    if o.source not in SOURCES:
        bad("objects.source", f"'{o.source}': expected one of {', '.join(SOURCES)}")
    if not 1 <= o.per_spec <= MAX_PER_SPEC:
        bad("objects.per_spec", f"{o.per_spec}: must lie in [1, {MAX_PER_SPEC}]")
    unknown = [f for f in o.factories if f not in FACTORIES]
    if unknown:
        bad("objects.factories", f"{unknown}: expected some of {', '.join(FACTORIES)}")
    if not (math.isfinite(o.timeout_s) and 0 < o.timeout_s <= MAX_TIMEOUT_S):
        bad("objects.timeout_s", f"{o.timeout_s}: must be a finite number of seconds in "
            f"(0, {MAX_TIMEOUT_S:g}]")
    for i in o.ids:
        problem = _id_problem(i, o.source)
        if problem:
            bad("objects.ids", f"{i!r} {problem}")
    unknown = sorted(set(r.joints.types) - set(JOINT_TYPES))
    if unknown or not r.joints.types:
        bad("joints.types", f"{unknown or 'empty'}: expected some of {', '.join(JOINT_TYPES)}")
    if r.joints.others not in OTHERS:
        bad("joints.others", f"'{r.joints.others}': expected one of {', '.join(OTHERS)}")
    if not 0 <= r.joints.max_per_object <= MAX_PER_JOINT:
        bad("joints.max_per_object", f"{r.joints.max_per_object}: must lie in "
            f"[0, {MAX_PER_JOINT}] (0: every target joint)")
    lo, hi = r.joints.continuous_range_deg
    if not -7200 <= lo < hi <= 7200:
        bad("joints.continuous_range_deg", f"[{lo}, {hi}]: need -7200 <= lo < hi <= 7200 "
            "(degrees)")
    if not MIN_FACE_BUDGET <= o.face_budget <= MAX_FACE_BUDGET:
        bad("objects.face_budget", f"{o.face_budget}: must lie in [{MIN_FACE_BUDGET}, "
            f"{MAX_FACE_BUDGET}]")
    v = r.variants
    if not 1 <= v.per_joint <= MAX_PER_JOINT:
        bad("variants.per_joint", f"{v.per_joint}: must lie in [1, {MAX_PER_JOINT}]")
    if len(v.scale_range) != 2 or not all(math.isfinite(x) for x in v.scale_range) or \
            not 0 < v.scale_range[0] <= v.scale_range[1] <= MAX_SCALE:
        bad("variants.scale_range", f"{list(v.scale_range)}: need 0 < min <= max <= "
            f"{MAX_SCALE:g}, finite")
    if not 0 <= v.texture_swap_prob <= 1:
        bad("variants.texture_swap_prob", "must lie in [0, 1]")
    if not MIN_TEXTURE <= v.texture_size <= MAX_TEXTURE:
        bad("variants.texture_size", f"{v.texture_size}: must lie in [{MIN_TEXTURE}, "
            f"{MAX_TEXTURE}] pixels")
    if v.textures not in TEXTURE_KINDS and not v.textures.startswith("dataset:") and \
            not Path(v.textures).is_dir():
        bad("variants.textures", f"'{v.textures}': expected one of {', '.join(TEXTURE_KINDS)}"
            ", dataset:ROOT or an existing folder of images")
    _check_render(bad, r.render)
    if not 0 <= r.split.test_share <= 1:
        bad("split.test_share", "must lie in [0, 1]")
    if not 0 <= r.split.val_share <= 1 - r.split.test_share:
        bad("split.val_share", f"must lie in [0, {1 - r.split.test_share:g}] (1 - test_share)")
    if not 1 <= r.shards.samples_per_shard <= MAX_PER_SHARD:
        bad("shards.samples_per_shard", f"{r.shards.samples_per_shard}: must lie in [1, "
            f"{MAX_PER_SHARD}]")
    try:
        r.plan.validate()
    except PlanError as exc:
        bad("plan", str(exc))


def _check_render(bad, render: RenderConfig) -> None:
    """The backend, its settings (keys its Settings knows, values it accepts), the
    timeout (finite, positive) and the retries."""
    from artgen.render import BACKENDS, backend_class
    if render.backend not in BACKENDS:
        bad("render.backend", f"'{render.backend}': expected one of {', '.join(BACKENDS)}")
    if not (math.isfinite(render.timeout_s) and 0 < render.timeout_s <= MAX_TIMEOUT_S):
        bad("render.timeout_s", f"{render.timeout_s}: must be a finite number of seconds in "
            f"(0, {MAX_TIMEOUT_S:g}]")
    if not 0 <= render.retries <= MAX_RETRIES:
        bad("render.retries", f"{render.retries}: must lie in [0, {MAX_RETRIES}]")
    try:
        settings = backend_class(render.backend).Settings
    except ImportError:               # the backend's package is absent: its own error later
        return
    known = {f.name for f in dataclasses.fields(settings)}
    unknown = sorted(set(render.settings) - known)
    if unknown:
        bad("render.settings", f"unknown for the {render.backend} backend: "
            f"{', '.join(unknown)} (it knows {', '.join(sorted(known))})")
    try:
        settings(**render.settings)
    except (TypeError, ValueError, ArtgenError) as exc:
        bad("render.settings", str(exc))


def parse_recipe(table: dict, path: str = "<recipe>") -> Recipe:
    """A validated recipe from a TOML-shaped table (left as it was: a table parsed
    twice gives the same recipe)."""
    recipe = parse_table(Recipe, copy.deepcopy(table), path)   # [plan] and [plan.camera]
    recipe.path = path                                            # are parsed as it recurses
    _check(path, recipe)
    return recipe


def load_recipe(path: str | Path, data_root: str | None = None) -> Recipe:
    """Read and validate a recipe; `data_root` overrides ``objects.data_root``."""
    path = Path(path)
    table = read_toml(path, "recipe")
    if not table:
        raise DataError(f"{path}: the recipe is empty (every field has a default, but an "
                        "empty file is more likely a mistake: write at least a name, or "
                        "start from asset_specs/demo.toml)")
    recipe = parse_recipe(table, str(path))
    if data_root:
        recipe.objects.data_root = str(data_root)
    o = recipe.objects
    if o.source == "partnet" and not o.data_root:
        raise SpecError(path, "objects.data_root", "a partnet recipe needs a dataset root "
                        "(set it here or pass --data-root)")
    if o.source == "static" and not (o.data_root or o.specs):
        raise SpecError(path, "objects.data_root", "a static recipe needs a mesh folder "
                        "(set it here or pass --data-root) or objects.specs")
    return recipe
