"""The data contract in code (docs/design.md): what a sample is made of.

One owner for the names and records every other part shares: shard member names
(``member(3, "depth") == "003.depth.exr"``), the schema version, the depth channel,
decoding a member into its array, the joint record and the whole ``meta.json`` of a
rendered variant. Writers (renderers, the build) and readers (loader, QA, verify,
exports) both go through here, so they cannot disagree.

Light on purpose: numpy, Pillow and OpenEXR only (the torch loader imports it).
"""
from __future__ import annotations

import numpy as np

from artgen.imageio import decode_exr, decode_png

SCHEMA_VERSION = 1
DEPTH_CHANNEL = "Z"
META = "meta.json"
#: what every view has; "links" (link-id maps) is optional
VIEW_KINDS = ("rgb", "depth", "fg", "part")
_SUFFIX = {"rgb": "png", "depth": "exr", "fg": "png", "part": "png", "links": "png"}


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
        return decode_exr(data)[DEPTH_CHANNEL]
    array = decode_png(data)
    if kind == "rgb":
        return array[..., :3]
    return array.astype(np.uint16) if kind == "links" else array


def joint_record(obj, joint) -> dict:
    """A joint as meta.json stores it: world (normalized) frame, `origin` a point on
    the axis, physical limits, and the links it moves."""
    return {"name": joint.name, "type": joint.type, "parent": joint.parent,
            "child": joint.child, "axis": np.asarray(joint.axis).tolist(),
            "origin": np.asarray(joint.origin).tolist(), "lower": joint.lower,
            "upper": joint.upper, "limited": joint.limited, "label": joint.label,
            "rest": joint.rest, "moves": obj.moved_links(joint.name) if joint.movable else []}


def sample_meta(variant, scene, plan, renderer: dict) -> dict:
    """meta.json of a variant rendered with `plan` (see docs/design.md, Shards)."""
    obj = variant.object
    return {
        "schema_version": SCHEMA_VERSION,
        "key": variant.key,
        "object": {"id": obj.name, "category": obj.category, "source": obj.source},
        "seed": variant.seed,
        "variant": variant.record(),
        "kind": "static" if variant.is_static else "articulated",
        "target_joint": None if variant.is_static else joint_record(
            obj, obj.joints[variant.joint]),
        "joints": [joint_record(obj, j) for j in obj.joint_order()],
        "links": scene.link_names,
        "part_links": scene.part_links,
        "lighting": scene.lighting.record(),
        "background": list(scene.background),
        "plan": plan.config.record(),
        "views": [{"index": i, **v.record()} for i, v in enumerate(plan.views)],
        "renderer": renderer,
        "depth": {"kind": "planar", "units": "normalized", "background": 0.0,
                  "channel": DEPTH_CHANNEL},
    }
