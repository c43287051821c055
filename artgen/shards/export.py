"""Exports of a build for existing code: the LARM paper's loader and LVSM's.

``larm`` (what ``data/data_mask.py`` of the LARM repository reads), per variant a
folder ``views_{object}_{joint}_{sx}_{sy}_{sz}_{tex}`` with, per joint state q,
``meta_{q:.2f}.json`` (``joint_pose``, ``sample_0.intrinsics`` 3x3,
``sample_0.input_frame_{i}.transform_matrix`` = c2w in Blender camera axes),
``color_{q:.2f}_in_{ii:02d}.png`` (RGBA, alpha = foreground), ``mask_...`` (part),
``depth_...exr`` (channel B, planar, background 1e10); and a list file whose lines
name ``.../opencv_cameras.json`` (the reader swaps that for ``meta_*`` and globs). That
reader needs states 0 and 1, exactly 32 frames per state, 512-pixel-high images and
depth within 5 units: a build that breaks one of these is refused with the reason.

``lvsm``: per variant ``{scene}.json`` = ``{scene_name, frames: [{image_path, fxfycxcy,
w2c}]}`` (OpenCV w2c, RGB images beside it), and ``scenes.txt`` listing the JSONs.
"""
from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np

from artgen.buildfolder import BuildFolder
from artgen.cameras import CV_TO_GL, Camera
from artgen.contract import META, decode, member
from artgen.errors import ArtgenError
from artgen.imageio import encode_exr, encode_png

FORMATS = ("larm", "lvsm")
LARM_FRAMES, LARM_HEIGHT, LARM_MAX_DEPTH, LARM_BACKGROUND = 32, 512, 5.0, 1e10
LVSM_MIN_FRAMES = 27


class ExportError(ArtgenError):
    """A build that the target format's reader cannot use, and why."""


def _texture_tag(meta: dict) -> str:
    swapped = [t for t in meta["variant"]["textures"].values() if t]
    return "orig" if not swapped else f"tex{meta['variant']['index']:03d}"


def _larm_check(key: str, meta: dict) -> dict[float, list[int]]:
    by_state: dict[float, list[int]] = {}
    for i, v in enumerate(meta["views"]):
        by_state.setdefault(round(float(v["q"]), 6), []).append(i)
    plan = meta["plan"]
    if plan["mode"] != "paired":
        raise ExportError(f"{key}: the larm format needs a paired plan (one camera set at "
                          f"every state); this build used '{plan['mode']}'")
    if 0.0 not in by_state or 1.0 not in by_state:
        raise ExportError(f"{key}: the larm format needs states 0 and 1 (has "
                          f"{sorted(by_state)})")
    bad = {q: len(ix) for q, ix in by_state.items() if len(ix) != LARM_FRAMES}
    if bad:
        raise ExportError(f"{key}: the LARM loader reads exactly {LARM_FRAMES} frames per "
                          f"state; this build has {bad} (set plan.views = {LARM_FRAMES})")
    names = {f"{q:.2f}" for q in by_state}
    if len(names) != len(by_state):
        raise ExportError(f"{key}: states {sorted(by_state)} collide when printed with %.2f")
    heights = {v["height"] for v in meta["views"]}
    if heights != {LARM_HEIGHT}:
        raise ExportError(f"{key}: the LARM loader needs images {LARM_HEIGHT} pixels high "
                          f"(it cannot resize); this build has {sorted(heights)}")
    return by_state


def export_larm_variant(key: str, members: dict[str, bytes], out: Path) -> Path:
    meta = json.loads(members[META])
    by_state = _larm_check(key, meta)
    v = meta["variant"]
    sx, sy, sz = (f"{s:.2f}" for s in v["scale"])
    name = f"views_{meta['object']['id']}_{meta['target_joint']['name']}_{sx}_{sy}_{sz}_" \
           f"{_texture_tag(meta)}"
    if "color" in name:
        raise ExportError(f"{name}: 'color' in a folder name breaks the LARM loader's "
                          "mask paths")
    final = out / name
    tmp = out / f".{name}.tmp"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    try:
        _write_larm_states(key, meta, members, by_state, tmp)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    if final.exists():
        shutil.rmtree(final)
    os.replace(tmp, final)
    return final


def _write_larm_states(key: str, meta: dict, members: dict[str, bytes],
                       by_state: dict[float, list[int]], tmp: Path) -> None:
    for q, views in sorted(by_state.items()):
        tag = f"{q:.2f}"
        sample = {}
        for ii, i in enumerate(views):
            cam = Camera.from_record(meta["views"][i])
            if ii == 0:
                sample["intrinsics"] = cam.K.tolist()
            sample[f"input_frame_{ii}"] = {"transform_matrix": (cam.c2w @ CV_TO_GL).tolist()}
            rgb, fg = decode(members, i, "rgb"), decode(members, i, "fg")
            (tmp / f"color_{tag}_in_{ii:02d}.png").write_bytes(
                encode_png(np.dstack([rgb, fg]).astype(np.uint8)))
            (tmp / f"mask_{tag}_in_{ii:02d}.png").write_bytes(members[member(i, "part")])
            depth = decode(members, i, "depth")
            if depth.max(initial=0) >= LARM_MAX_DEPTH:
                raise ExportError(f"{key}: view {i} has depth {depth.max():.2f}; the LARM "
                                  f"loader clips at {LARM_MAX_DEPTH}")
            depth = np.where(depth > 0, depth, LARM_BACKGROUND).astype(np.float32)
            (tmp / f"depth_{tag}_in_{ii:02d}.exr").write_bytes(
                encode_exr({"R": depth, "G": depth, "B": depth}))
        (tmp / f"meta_{tag}.json").write_text(json.dumps(
            {"joint_pose": q, "key": key, "sample_0": sample}, indent=1))


def export_lvsm_variant(key: str, members: dict[str, bytes], out: Path) -> Path:
    meta = json.loads(members[META])
    scene = key.replace(".", "_")
    images = out / scene
    tmp = out / f".{scene}.tmp"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    frames = []
    for i, record in enumerate(meta["views"]):
        cam = Camera.from_record(record)
        (tmp / f"{i:03d}.png").write_bytes(members[member(i, "rgb")])   # 3-channel RGB
        frames.append({"image_path": str((images / f"{i:03d}.png").resolve()),
                       "fxfycxcy": cam.fxfycxcy, "w2c": cam.w2c.tolist(), "q": record["q"]})
    if images.exists():
        shutil.rmtree(images)
    os.replace(tmp, images)
    path = out / f"{scene}.json"
    path.write_text(json.dumps({"scene_name": scene, "frames": frames}))
    return path


def export(folder: str | Path, fmt: str, out: str | Path, split: str | None = None) -> dict:
    """Export every sample (of `split`, or all) of a build; returns counts and paths."""
    folder, out = Path(folder), Path(out)
    if fmt not in FORMATS:
        raise ExportError(f"unknown export format '{fmt}' (choose {', '.join(FORMATS)})")
    out.mkdir(parents=True, exist_ok=True)
    written, warnings = [], []
    for key, members in BuildFolder(folder).samples(split):
        if fmt == "larm":
            written.append(export_larm_variant(key, members, out))
        else:
            path = export_lvsm_variant(key, members, out)
            n = len(json.loads(members[META])["views"])
            if n < LVSM_MIN_FRAMES:
                warnings.append(f"{key}: {n} frames; LVSM's shipped config needs at least "
                                f"{LVSM_MIN_FRAMES}")
            written.append(path)
    if fmt == "larm":
        listing = out / "list.txt"
        listing.write_text("".join(f"{p.resolve()}/opencv_cameras.json\n" for p in written))
    else:
        listing = out / "scenes.txt"
        listing.write_text("".join(f"{p.resolve()}\n" for p in written))
    return {"format": fmt, "variants": len(written), "list": str(listing),
            "warnings": warnings}
