"""Exports of a build for other code's readers, which take them as they are.

``larm``: what the LARM repository's ``data/data_mask.py`` reads in part mode (as its
trainer builds it). Per variant a folder ``views_{key}`` with, per joint state q,
``meta_{q:.2f}.json`` (``joint_pose`` = q; ``sample_0.intrinsics``, one 3x3 K for the
state; ``sample_0.input_frame_{i}.transform_matrix`` = c2w in Blender camera axes, for
i < 32), ``color_{q:.2f}_in_{ii:02d}.png`` (RGBA, alpha = foreground),
``mask_...png`` (part, 0/255) and ``depth_...exr`` (float32 channels R, G, B = planar
depth, 1e10 where there is no surface); and ``list.txt``, whose lines name
``.../views_{key}/opencv_cameras.json`` (the reader swaps that for ``meta_*`` and
globs). That reader needs states 0.00 and 1.00, exactly 32 frames per state that
share one K, images as high as its config's ``resolution`` (512 as shipped; ``resolution`` here; it
cannot resize depth), every surface within 5
units of the camera (it clips depth at 5) and no ``color`` in any path but the file
name's (it finds masks and depths by replacing it).

``lvsm``: what LVSM's ``data/dataset_scene.py`` reads: one static scene per (variant,
joint state), ``{scene}/{scene}.json`` = ``{scene_name, frames: [{image_path, fxfycxcy,
w2c, q}]}`` (OpenCV w2c, 3-channel RGB images beside it, paths absolute) with scene
names ``{key}_q0p50`` (no dots; static samples: ``{key}``), and ``scenes.txt`` listing
the JSONs. Its windows of frames must come from one state, and its shipped config needs
at least 27 frames a scene.

Every sample is checked against the reader's constraints before anything is written
(a refused export writes nothing, not even `out`); every output path is built from a
sample key checked to be a name; each sample's bytes are checked against the index's
sha256 as they are read; each folder is written whole into a temporary one and
renamed. `out` must be new or empty; with `overwrite` only the folders and the list
file this export writes are replaced, nothing else in `out` is touched.
"""
from __future__ import annotations

import json
import os
import shutil
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from artgen.cameras import CV_TO_GL, Camera
from artgen.contract import (META, OBJECT_RADIUS, decode, member, meta_problems, name_problem,
                             upgrade_meta)
from artgen.errors import ArtgenError, DataError
from artgen.files import write_bytes
from artgen.imageio import encode_exr, encode_png
from artgen.shards.folder import open_build
from artgen.shards.tar import iter_shard, sample_sha256

FORMATS = ("larm", "lvsm")
LARM_FRAMES, LARM_HEIGHT, LARM_MAX_DEPTH, LARM_BACKGROUND = 32, 512, 5.0, 1e10
LVSM_MIN_FRAMES = 27
MAX_RESOLUTION = 16384       # pixels per side: the largest image GL renderers draw


class ExportError(ArtgenError):
    """A build that the target format's reader cannot use, and why."""


@dataclass
class Unit:
    """One folder the export writes: its name and the views (by state) that fill it."""
    name: str
    key: str
    states: dict[float, list[int]] = field(default_factory=dict)


def _by_state(meta: dict) -> dict[float, list[int]]:
    out: dict[float, list[int]] = {}
    for i, v in enumerate(meta["views"]):
        out.setdefault(round(float(v["q"]), 6), []).append(i)
    return dict(sorted(out.items()))


def _tag(q: float) -> str:
    return f"{q:.2f}"


#: a problem a sample has for a reader: (what is wrong, how to fix it)
Problem = tuple[str, str]


def _larm_problems(meta: dict, states: dict[float, list[int]], resolution: int
                   ) -> list[Problem]:
    """Everything the LARM loader cannot take in one sample, each with its fix."""
    out = []
    paired = meta["plan"]["mode"] == "paired"
    if not paired:
        out.append(("the LARM loader reads one camera set at every state (a paired plan); "
                    f"this build's plan is '{meta['plan']['mode']}'",
                    f'plan.mode = "paired", plan.views = {LARM_FRAMES}, plan.states = '
                    "[0.0, ..., 1.0]"))
    elif 0.0 not in states or 1.0 not in states:
        out.append((f"the LARM loader needs states 0 and 1 (this build has "
                    f"{sorted(states)})", "plan.states from 0.0 to 1.0"))
    if paired:
        bad = {q: len(v) for q, v in states.items() if len(v) != LARM_FRAMES}
        if bad:
            out.append((f"the LARM loader reads exactly {LARM_FRAMES} frames per state "
                        f"(this build has {bad})", f"plan.views = {LARM_FRAMES}"))
        if len({_tag(q) for q in states}) != len(states):
            out.append((f"states {sorted(states)} collide when printed with %.2f",
                        "plan.states at least 0.01 apart"))
    heights = sorted({v["height"] for v in meta["views"]})
    if heights != [resolution]:
        out.append((f"the LARM loader needs images {resolution} pixels high, its config's "
                    f"`resolution` (it cannot resize depth); this build has {heights}",
                    f"build with plan.camera.height = width = {resolution}, or export with "
                    f"--resolution {heights[0]} for a LARM config whose resolution is "
                    f"{heights[0]}"))
    for q, views in states.items():
        k = [meta["views"][i]["fxfycxcy"] for i in views]
        differ = next((i for i, x in zip(views, k) if not np.allclose(x, k[0], rtol=1e-9)),
                      None)
        if differ is not None:
            out.append((f"frames of one state have other intrinsics (state {_tag(q)}, "
                        f"frames {views[0]} and {differ}); the LARM loader reads one K per "
                        "state", 'plan.camera.intrinsics = "per_variant" or "fixed"'))
            break
    far = max(float(np.linalg.norm(np.asarray(v["c2w"])[:3, 3])) for v in meta["views"])
    if far + OBJECT_RADIUS >= LARM_MAX_DEPTH:
        out.append((f"a camera {far:.2f} units from the centre can see surfaces beyond "
                    f"{LARM_MAX_DEPTH:g}, where the LARM loader clips depth",
                    f"plan.camera.distance below {LARM_MAX_DEPTH - OBJECT_RADIUS:g}"))
    if "color" in meta["key"]:
        out.append(("'color' in a folder name breaks the LARM loader's mask and depth "
                    "paths", "an object or joint name without 'color'"))
    return out


def _lvsm_problems(states: dict[float, list[int]]) -> list[Problem]:
    short = {q: len(v) for q, v in states.items() if len(v) < LVSM_MIN_FRAMES}
    if short:
        return [(f"LVSM scenes are single states of at least {LVSM_MIN_FRAMES} frames "
                 f"(its shipped config); states {short} have fewer",
                 f"a paired plan, or a static one, of {LVSM_MIN_FRAMES} views or more")]
    return []


def _units(fmt: str, key: str, meta: dict, resolution: int
           ) -> tuple[list[Unit], list[Problem]]:
    """The folders one sample becomes, or why it cannot be exported."""
    problem = name_problem(key)
    if problem:
        return [], [(f"sample key {key!r} {problem}: it cannot name an output folder",
                     "rebuild with names that are names")]
    problems = meta_problems(meta)
    if problems:
        return [], [(p, "rebuild the sample (verify and QA name it)") for p in problems]
    states = _by_state(meta)
    if fmt == "larm":
        return [Unit(f"views_{key}", key, states)], _larm_problems(meta, states, resolution)
    static = meta.get("kind") == "static"
    units = [Unit(key if static else f"{key}_q{_tag(q).replace('.', 'p')}", key, {q: v})
             for q, v in states.items()]
    return units, _lvsm_problems(states)


def _refusal(fmt: str, folder: str, problems: dict[Problem, list[str]]) -> ExportError:
    """One error naming every distinct problem once, with how many samples have it,
    one of them, and its fix."""
    lines = [f"{fmt} export of {folder} refused: {len(problems)} problem"
             f"{'s' if len(problems) > 1 else ''}, each with its fix:"]
    for (what, fix), keys in problems.items():
        many = f"{len(keys)} samples, e.g. {keys[0]}" if len(keys) > 1 else keys[0]
        lines.append(f"  - {what} [{many}]; fix: {fix}")
    return ExportError("\n".join(lines))


def larm_meta(q: float, cameras: list[Camera], **extra) -> dict:
    """``meta_{q:.2f}.json`` of LARM's layouts: ``joint_pose``, and ``sample_0`` with the
    state's one 3x3 K and each frame's Blender-axes c2w (``input_frame_{i}``)."""
    sample = {"intrinsics": cameras[0].K.tolist()}
    for i, cam in enumerate(cameras):
        sample[f"input_frame_{i}"] = {"transform_matrix": (cam.c2w @ CV_TO_GL).tolist()}
    return {"joint_pose": q, **extra, "sample_0": sample}


def _write_larm(unit: Unit, meta: dict, members: dict[str, bytes], tmp: Path) -> None:
    for q, views in unit.states.items():
        tag = _tag(q)
        for ii, i in enumerate(views):
            rgb, fg = decode(members, i, "rgb"), decode(members, i, "fg")
            (tmp / f"color_{tag}_in_{ii:02d}.png").write_bytes(
                encode_png(np.dstack([rgb, fg]).astype(np.uint8)))
            (tmp / f"mask_{tag}_in_{ii:02d}.png").write_bytes(members[member(i, "part")])
            depth = decode(members, i, "depth")
            if depth.max(initial=0) >= LARM_MAX_DEPTH:
                raise ExportError(f"{unit.key}: view {i} has depth {depth.max():.2f}; the "
                                  f"LARM loader clips at {LARM_MAX_DEPTH:g}")
            depth = np.where(depth > 0, depth, LARM_BACKGROUND).astype(np.float32)
            (tmp / f"depth_{tag}_in_{ii:02d}.exr").write_bytes(
                encode_exr({"R": depth, "G": depth, "B": depth}))
        cameras = [Camera.from_record(meta["views"][i]) for i in views]
        (tmp / f"meta_{tag}.json").write_text(json.dumps(
            larm_meta(q, cameras, key=unit.key), indent=1))


def _write_lvsm(unit: Unit, meta: dict, members: dict[str, bytes], tmp: Path,
                final: Path) -> None:
    frames = []
    for q, views in unit.states.items():
        for ii, i in enumerate(views):
            cam = Camera.from_record(meta["views"][i])
            (tmp / f"{ii:03d}.png").write_bytes(members[member(i, "rgb")])   # RGB, 3 channels
            frames.append({"image_path": str(final.resolve() / f"{ii:03d}.png"),
                           "fxfycxcy": cam.fxfycxcy, "w2c": cam.w2c.tolist(), "q": q})
    (tmp / f"{unit.name}.json").write_text(json.dumps({"scene_name": unit.name,
                                                       "frames": frames}))


def _place(tmp: Path, final: Path) -> None:
    """Move the finished `tmp` folder to `final`, replacing a folder there."""
    if final.exists():
        old = final.with_name(f".{final.name}.old-{os.getpid()}")
        os.replace(final, old)
        os.replace(tmp, final)
        shutil.rmtree(old)
    else:
        os.replace(tmp, final)


def _check_out(out: Path, fmt: str, overwrite: bool) -> None:
    if out.exists() and not out.is_dir():
        raise ExportError(f"{out} exists and is not a folder")
    if out.is_dir() and any(out.iterdir()) and not overwrite:
        raise ExportError(f"{out} is not empty; choose a new folder or pass --overwrite "
                          "(which replaces only what this export writes)")
    if fmt == "larm" and "color" in str(out.resolve()):
        raise ExportError(f"{out.resolve()}: the LARM loader replaces every 'color' in an "
                          "image's path to find its mask and depth; choose an --out whose "
                          "path has no 'color'")


def export(folder: str | Path, fmt: str, out: str | Path, split: str | None = None,
           overwrite: bool = False, resolution: int = LARM_HEIGHT) -> dict:
    """Export every sample (of `split`, or all) of a build; returns counts and paths.
    `resolution` (larm) is the `resolution` of the LARM config that will read it."""
    if fmt not in FORMATS:
        raise ExportError(f"unknown export format '{fmt}' (choose {', '.join(FORMATS)})")
    if not isinstance(resolution, int) or not 1 <= resolution <= MAX_RESOLUTION:
        raise ExportError(f"resolution {resolution!r}: expected whole pixels in 1..{MAX_RESOLUTION}")
    build, out = open_build(folder).require(), Path(out)
    _check_out(out, fmt, overwrite)
    entries = {e.key: e for e in build.index(split)}
    shards = build.shards(split)
    plan: dict[str, list[Unit]] = {}
    problems: dict[Problem, list[str]] = {}
    names = set()
    for shard in shards:                        # 1) every sample checked, nothing written
        for key, meta, _ in iter_shard(str(build.shard_path(shard)), lambda k, m: set()):
            if key not in entries or entries[key].shard != shard:
                problems.setdefault((f"a sample in {shard} is not in the index",
                                     "artgen shards verify, then rebuild"), []).append(key)
                continue
            units, bad = _units(fmt, key, upgrade_meta(meta), resolution)
            clash = names & {u.name for u in units}
            if clash:
                bad.append((f"output folder {sorted(clash)[0]} twice", "distinct keys"))
            for problem in bad:
                problems.setdefault(problem, []).append(key)
            names |= {u.name for u in units}
            plan[key] = units
    for k in sorted(set(entries) - set(plan)):
        problems.setdefault((f"a sample of the index is missing from shard "
                             f"{entries[k].shard}", "artgen shards verify, then rebuild"),
                            []).append(k)
    if problems:
        raise _refusal(fmt, build.where, problems)
    out.mkdir(parents=True, exist_ok=True)       # 2) write, checking every sample's bytes
    written = []
    for shard in shards:
        for key, members in build.read_shard(shard).items():
            if key not in plan:
                continue
            if sample_sha256(members) != entries[key].sha256:
                raise DataError(f"{build.shard_path(shard)}: sample {key} differs from its "
                                "checksum in the index (corrupt); export stopped")
            meta = upgrade_meta(json.loads(members[META]))
            for unit in plan[key]:
                final = out / unit.name
                if final.resolve().parent != out.resolve():
                    raise ExportError(f"{unit.name}: leaves {out}")
                tmp = out / f".{unit.name}.tmp-{os.getpid()}"
                shutil.rmtree(tmp, ignore_errors=True)
                tmp.mkdir()
                try:
                    if fmt == "larm":
                        _write_larm(unit, meta, members, tmp)
                    else:
                        _write_lvsm(unit, meta, members, tmp, final)
                    _place(tmp, final)
                except BaseException:
                    shutil.rmtree(tmp, ignore_errors=True)
                    raise
                written.append(final)
    if fmt == "larm":
        listing = out / "list.txt"
        text = "".join(f"{p.resolve()}/opencv_cameras.json\n" for p in written)
    else:
        listing = out / "scenes.txt"
        text = "".join(f"{(p / (p.name + '.json')).resolve()}\n" for p in written)
    write_bytes(listing, text.encode())
    return {"format": fmt, "samples": len(plan), "folders": len(written),
            "list": str(listing)}
