"""A rendered variant: arrays for every view plus the metadata of the contract.

Backends produce RGB, planar depth and a link-id map per view; masks derive from the
id map here, once for every backend: ``fg = ids > 0`` and ``part = ids in part links``
(depth is zeroed wherever no surface was hit, so ``fg == depth > 0`` holds exactly).
The per-view members are the contract's file names; the same bytes go into view
folders (:func:`write_viewset`) and tar shards.
"""
from __future__ import annotations

import json
import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from artgen.cameras import Camera
from artgen.contract import DEPTH_CHANNEL, META, decode, member
from artgen.errors import UsageError
from artgen.imageio import encode_exr, encode_png


@dataclass
class ViewSet:
    rgb: np.ndarray          # (N, H, W, 3) uint8, sRGB on the background colour
    depth: np.ndarray        # (N, H, W) float32, planar, 0 = no surface
    ids: np.ndarray          # (N, H, W) uint16, 0 = background, k+1 = link k
    meta: dict               # meta.json

    def __len__(self) -> int:
        return len(self.rgb)

    @property
    def part_ids(self) -> np.ndarray:
        return np.asarray(self.meta["part_links"], dtype=np.int64) + 1

    def fg_of(self, ids: np.ndarray) -> np.ndarray:
        """The 0/255 foreground mask of an id map (or a stack of them)."""
        return np.where(ids > 0, 255, 0).astype(np.uint8)

    def part_of(self, ids: np.ndarray) -> np.ndarray:
        """The 0/255 part mask: pixels of every link the target joint moves."""
        return np.where(np.isin(ids, self.part_ids), 255, 0).astype(np.uint8)

    @property
    def fg(self) -> np.ndarray:
        return self.fg_of(self.ids)

    @property
    def part(self) -> np.ndarray:
        return self.part_of(self.ids)

    def camera(self, i: int) -> Camera:
        return Camera.from_record(self.meta["views"][i])

    def q(self, i: int) -> float:
        return float(self.meta["views"][i]["q"])

    def members(self, i: int, links: bool = False) -> dict[str, bytes]:
        """The files of view i, named as in the contract (``000.rgb.png``, ...)."""
        ids = self.ids[i]
        out = {
            member(i, "rgb"): encode_png(self.rgb[i]),
            member(i, "depth"): encode_exr({DEPTH_CHANNEL: self.depth[i]}),
            member(i, "fg"): encode_png(self.fg_of(ids)),
            member(i, "part"): encode_png(self.part_of(ids)),
        }
        if links:
            out[member(i, "links")] = encode_png(
                ids.astype(np.uint8 if ids.max(initial=0) < 256 else np.uint16))
        return out

    def all_members(self, links: bool = False) -> dict[str, bytes]:
        out = {META: json.dumps(self.meta, indent=1).encode()}
        for i in range(len(self)):
            out.update(self.members(i, links))
        return out

    @classmethod
    def from_members(cls, members: dict[str, bytes]) -> "ViewSet":
        """Inverse of :meth:`all_members`; ids come from `links` when stored, else from
        masks: the first static link's id off the part, the first part link's on it)."""
        meta = json.loads(members[META])
        n = len(meta["views"])
        rgb, depth, ids = [], [], []
        part_links = meta["part_links"]
        static = next(k for k in range(len(meta["links"])) if k not in part_links) + 1
        first_part = part_links[0] + 1 if part_links else static
        for i in range(n):
            rgb.append(decode(members, i, "rgb"))
            depth.append(decode(members, i, "depth"))
            if member(i, "links") in members:
                ids.append(decode(members, i, "links"))
            else:
                fg = decode(members, i, "fg") > 0
                part = decode(members, i, "part") > 0
                ids.append(np.where(part, first_part, np.where(fg, static, 0)).astype(np.uint16))
        return cls(np.stack(rgb), np.stack(depth).astype(np.float32), np.stack(ids), meta)


def assemble(rgb: np.ndarray, depth: np.ndarray, ids: np.ndarray, meta: dict) -> ViewSet:
    """A ViewSet from backend arrays (taken over, not copied), enforcing the label
    invariants of the contract: no depth without a surface id and no id without depth."""
    depth = depth.astype(np.float32, copy=False)
    ids = ids.astype(np.uint16, copy=False)
    np.copyto(depth, 0.0, where=ids == 0)
    ids[~(depth > 0)] = 0
    return ViewSet(np.ascontiguousarray(rgb, dtype=np.uint8), depth, ids, meta)


def write_viewset(views: ViewSet, out_dir: str | Path, links: bool = False,
                  overwrite: bool = False) -> Path:
    """Write the view files and meta.json into `out_dir`, atomically.

    Everything goes into a hidden sibling folder first, which is renamed into place
    when complete: a reader never sees a half-written folder.
    """
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise UsageError(f"{out_dir} exists and is not a folder")
    if out_dir.exists() and not overwrite:
        raise FileExistsError(f"{out_dir} exists (pass overwrite=True to replace it)")
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.", dir=out_dir.parent))
    try:
        for name, data in views.all_members(links).items():
            (tmp / name).write_bytes(data)
        if out_dir.exists():
            old = out_dir.with_name(f".{out_dir.name}.old-{os.getpid()}")
            out_dir.rename(old)
            tmp.rename(out_dir)
            shutil.rmtree(old)
        else:
            tmp.rename(out_dir)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out_dir


def read_viewset(folder: str | Path) -> ViewSet:
    folder = Path(folder)
    return ViewSet.from_members({p.name: p.read_bytes() for p in folder.iterdir()
                                 if p.is_file()})
