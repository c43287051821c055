"""The data contract in code (docs/design.md): what a sample is made of.

One owner for the names and records every other part shares: shard member names
(``member(3, "depth") == "003.depth.exr"``), the schema version, the depth channel,
decoding a member into its array, the joint record and the whole ``meta.json`` of a
rendered variant. Writers (renderers, the build) and readers (loader, QA, verify,
exports) both go through here, so they cannot disagree.

Light on purpose: numpy, Pillow and OpenEXR only (the torch loader imports it).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from artgen.imageio import decode_exr, decode_png

#: 3: depth in the EXR channel "Y" (OpenCV and imageio read it as the array; a lone "Z"
#: channel they return as zeros). 2: Arrow-typeable metadata (texture records as a list,
#: no mixed-type seed path, hdri a string). 1 and 2 are still read (:func:`upgrade_meta`)
SCHEMA_VERSION = 3
SUPPORTED_VERSIONS = (1, 2, 3)
DEPTH_CHANNEL = "Y"
LEGACY_DEPTH_CHANNEL = "Z"          # schema 1 and 2
META = "meta.json"
#: every normalized variant lies in this sphere about the origin, at every state
OBJECT_RADIUS = 0.5
#: what every view has; "links" (link-id maps) is optional
VIEW_KINDS = ("rgb", "depth", "fg", "part")
_SUFFIX = {"rgb": "png", "depth": "exr", "fg": "png", "part": "png", "links": "png"}


def name_problem(name: str) -> str | None:
    """Why `name` cannot be an object id, joint name or sample key, or None: they are
    names, never paths (no '/', '\\', '..', not empty) and hold no '.' (webdataset
    splits member names at the first dot) and no control characters."""
    if not isinstance(name, str) or not name:
        return "is empty"
    if "/" in name or "\\" in name:
        return "contains a path separator"
    if "." in name:
        return "contains '.' (webdataset splits keys at dots)"
    if any(ord(c) < 32 or ord(c) == 127 for c in name):
        return "contains control characters"
    return None


def sample_key(obj: str, joint: str, index: int) -> str:
    """The key of variant `index` of `obj`'s `joint`: a shard's sample name."""
    return f"{obj}_{joint}_{index:03d}"


def shard_name(split: str, number: int) -> str:
    """The file name of shard `number` of `split`."""
    return f"{split}-{number:06d}.tar"


def is_shard_name(name: str) -> bool:
    """Whether a file name is one :func:`shard_name` makes (a user's backup.tar is not)."""
    split, _, rest = name.partition("-")
    return bool(split) and split.isalpha() and len(rest) == 10 and rest.endswith(".tar") \
        and rest[:6].isdigit()


def depth_channel(channels: dict[str, np.ndarray]) -> np.ndarray:
    """The planar depth of a depth EXR's channels: "Y", or "Z" as schema 1 and 2
    stored it."""
    return channels[DEPTH_CHANNEL if DEPTH_CHANNEL in channels else LEGACY_DEPTH_CHANNEL]


def member(i: int, kind: str) -> str:
    """The shard member (and view-folder file) name of view `i`'s `kind`."""
    return f"{i:03d}.{kind}.{_SUFFIX[kind]}"


def view_members(views, kinds=VIEW_KINDS) -> set[str]:
    """The member names of `kinds` of every view index in `views`."""
    return {member(i, kind) for i in views for kind in kinds}


def decode(members: dict[str, bytes], i: int, kind: str) -> np.ndarray:
    """View `i`'s `kind` as an array: rgb (H, W, 3) uint8, depth (H, W) float32,
    fg/part (H, W) uint8 0/255, links (H, W) uint16. KeyError when it is missing."""
    data = members[member(i, kind)]
    if kind == "depth":
        return depth_channel(decode_exr(data))
    array = decode_png(data)
    if kind == "rgb":
        return array[..., :3]
    return array.astype(np.uint16) if kind == "links" else array


def decode_member(name: str, data: bytes) -> np.ndarray | None:
    """A view member by its name ("003.depth.exr") as :func:`decode` gives it; None for
    any other name (``meta.json``): a decoder for `webdataset`'s ``.decode()``."""
    parts = name.rsplit("/", 1)[-1].lstrip(".").split(".")   # webdataset passes ".003..."
    if len(parts) != 3 or not parts[0].isdigit() or parts[1] not in _SUFFIX:
        return None
    i, kind = int(parts[0]), parts[1]
    return decode({member(i, kind): data}, i, kind)


def meta_problems(meta) -> list[str]:
    """What is missing or malformed in a meta.json for the readers (loader, QA, exports,
    verify): the fields they use, with their types. [] when it is fine."""
    if not isinstance(meta, dict):
        return [f"{META} is not a JSON object"]
    problems = []
    for name, kind in (("schema_version", int), ("key", str), ("object", dict),
                       ("views", list)):
        if not isinstance(meta.get(name), kind):
            problems.append(f"{META} lacks '{name}' ({kind.__name__})" if name not in meta
                            else f"{META}: '{name}' is not a {kind.__name__}")
    joint = meta.get("target_joint")
    if joint is not None and not (isinstance(joint, dict) and all(
            k in joint for k in ("type", "axis", "origin", "lower", "upper"))):
        problems.append(f"{META}: 'target_joint' lacks type, axis, origin, lower or upper")
    for i, view in enumerate(meta.get("views") or []):
        problem = _view_problem(view)
        if problem:
            problems.append(f"{META}: views[{i}] {problem}")
            break
    return problems


def _view_problem(view) -> str | None:
    if not isinstance(view, dict):
        return "is not an object"
    try:
        c2w = np.asarray(view["c2w"], dtype=np.float64)
        intrinsics = np.asarray(view["fxfycxcy"], dtype=np.float64)
        size = (int(view["width"]), int(view["height"]))
        q = float(view["q"])
    except KeyError as exc:
        return f"lacks {exc}"
    except (TypeError, ValueError) as exc:
        return f"has a malformed field ({exc})"
    if c2w.shape != (4, 4) or intrinsics.shape != (4,):
        return "has a c2w that is not 4x4 or fxfycxcy that is not 4 numbers"
    if not (np.isfinite(c2w).all() and np.isfinite(intrinsics).all() and np.isfinite(q)
            and min(size) > 0):
        return "has non-finite or empty camera values"
    return None


def texture_records(textures: dict) -> list[dict]:
    """A variant's texture draw ({material key: texture record or None}) as records of
    one shape, one per material group, sorted: material, swapped, source ("procedural",
    "file" or "" when not swapped), look, seed, path."""
    out = []
    for material in sorted(textures):
        t = textures[material] or {}
        out.append({"material": material, "swapped": bool(t),
                    "source": t.get("source", ""), "look": t.get("look", ""),
                    "seed": int(t.get("seed", 0)), "path": t.get("path", "")})
    return out


def upgrade_meta(meta: dict) -> dict:
    """meta.json of any supported schema version as the current one (in memory)."""
    if meta.get("schema_version") == 2:             # only the depth channel changed
        return dict(meta, schema_version=SCHEMA_VERSION)
    if meta.get("schema_version") == 1:
        meta = dict(meta, schema_version=SCHEMA_VERSION)
        variant = dict(meta.get("variant", {}))
        variant.pop("seed_path", None)
        if isinstance(variant.get("textures"), dict):
            variant["textures"] = texture_records(variant["textures"])
        meta["variant"] = variant
        if isinstance(meta.get("lighting"), dict):
            meta["lighting"] = dict(meta["lighting"], hdri=meta["lighting"].get("hdri") or "")
    return meta


def joint_record(obj, joint, parent_pose: np.ndarray | None = None) -> dict:
    """A joint as meta.json stores it: world (normalized) frame, `origin` a point on
    the axis, physical limits, and the links it moves. `parent_pose` is the parent
    link's displacement in the variant's held configuration (other joints held open
    move the joints below them); the axis and origin are given there."""
    axis, origin = np.asarray(joint.axis, float), np.asarray(joint.origin, float)
    if parent_pose is not None:
        axis, origin = parent_pose[:3, :3] @ axis, parent_pose[:3, :3] @ origin + \
            parent_pose[:3, 3]
    return {"name": joint.name, "type": joint.type, "parent": joint.parent,
            "child": joint.child, "axis": axis.tolist(), "origin": origin.tolist(),
            "lower": joint.lower, "upper": joint.upper, "limited": joint.limited,
            "label": joint.label, "rest": joint.rest,
            "moves": obj.moved_links(joint.name) if joint.movable else []}


@dataclass(frozen=True)
class Provenance:
    """Where a build's sample comes from, as meta.json records it: the object's source
    (`partnet-mobility:ID`, a spec, never the machine's path), the split and the recipe."""
    source: str
    split: str
    recipe: str


def sample_meta(variant, scene, plan, renderer: dict,
                provenance: Provenance | None = None) -> dict:
    """meta.json of a variant rendered with `plan` (see docs/design.md, Shards); a
    build's samples also say their `provenance`."""
    obj = variant.object
    posed = obj.link_transforms(q=variant.configuration(0.0))     # the target at q=0
    source = provenance.source if provenance else obj.source
    built = {"split": provenance.split, "recipe": provenance.recipe} if provenance else {}
    return {
        "schema_version": SCHEMA_VERSION,
        "key": variant.key,
        "object": {"id": obj.name, "category": obj.category, "source": source},
        "seed": variant.seed,
        "variant": variant.record(),
        "kind": "static" if variant.is_static else "articulated",
        "target_joint": None if variant.is_static else joint_record(
            obj, obj.joints[variant.joint], posed[obj.joints[variant.joint].parent]),
        "joints": [joint_record(obj, j, posed[j.parent]) for j in obj.joint_order()],
        "links": scene.link_names,
        "part_links": scene.part_links,
        "lighting": scene.lighting.record(),
        "background": list(scene.background),
        "plan": plan.config.record(),
        "views": [{"index": i, **v.record()} for i, v in enumerate(plan.views)],
        "renderer": renderer,
        "depth": {"kind": "planar", "units": "normalized", "background": 0.0,
                  "channel": DEPTH_CHANNEL},
        **built,
    }
