"""Decoding: the views a sample gives a training step, and their tensors.

`choose_views` picks the inputs and targets of one sample (`view_rng` seeds it per
seed, epoch and key, so the loader and `artgen.shards.hub` pick alike); `views_for`
checks a sample's meta.json first; `decode_sample` decodes only the chosen views,
resized, into the tensors of `artgen.shards.loader`'s docstring.
"""
from __future__ import annotations

import json
import zlib
from typing import Sequence

import numpy as np
import torch

from artgen.cameras import Camera, plucker
from artgen.contract import META, decode, meta_problems
from artgen.errors import DataError


#: where the targets are drawn from: the views that are not inputs (artgen's default),
#: or all of them, an input view included (LARM's data_mask.py)
TARGETS_FROM = ("others", "all")
#: the RGB given: as stored (composited on the background, its anti-aliased fringe
#: kept), or LARM's: the foreground pasted on white with the binary mask as alpha
RGB = ("stored", "fg_on_white")


def choose_views(qs: Sequence[float], inputs: int, targets: int,
                 rng: np.random.Generator, pretrain: bool = False,
                 targets_from: str = "others") -> list[int]:
    """`inputs` views at q=0, `inputs` at q=1, then `targets` from the rest (or, with
    `targets_from` "all", from every view); with `pretrain` (static objects, the
    paper's first stage) `inputs` views then `targets`, any state."""
    qs = np.asarray(qs)
    if pretrain:
        if len(qs) < inputs + targets:
            raise DataError(f"a sample has {len(qs)} views; {inputs + targets} are needed")
        return [int(i) for i in rng.choice(len(qs), inputs + targets, replace=False)]
    zero, one = np.flatnonzero(qs == 0.0), np.flatnonzero(qs == 1.0)
    if len(zero) < inputs or len(one) < inputs:
        raise DataError(f"a sample has {len(zero)} views at q=0 and {len(one)} at q=1; "
                         f"{inputs} of each are needed")
    a = rng.choice(zero, inputs, replace=False)
    b = rng.choice(one, inputs, replace=False)
    rest = np.arange(len(qs)) if targets_from == "all" else \
        np.setdiff1d(np.arange(len(qs)), np.concatenate([a, b]))
    if len(rest) < targets:
        raise DataError(f"a sample has {len(rest)} views left for {targets} targets")
    return [int(i) for i in np.concatenate([a, b, rng.choice(rest, targets, replace=False)])]


def _resize(array: np.ndarray, size: tuple[int, int], nearest: bool) -> np.ndarray:
    from PIL import Image
    h, w = size
    if array.shape[:2] == (h, w):
        return array
    if array.dtype == np.float32:
        image = Image.fromarray(array, mode="F")
    else:
        image = Image.fromarray(array)
    resample = Image.Resampling.NEAREST if nearest else Image.Resampling.BILINEAR
    return np.asarray(image.resize((w, h), resample))


def view_rng(seed: int, epoch: int, key: str) -> np.random.Generator:
    """The stream a sample's views are chosen from in an epoch (the loader's and
    `artgen.shards.hub`'s alike)."""
    return np.random.default_rng([seed, epoch, zlib.crc32(b"views"),
                                  zlib.crc32(str(key).encode())])


def views_for(key: str, meta: dict, inputs: int, targets: int, seed: int, epoch: int,
              pretrain: bool = False, targets_from: str = "others") -> list[int]:
    """The views of sample `key` in `epoch`, after checking its meta.json (a DataError
    naming what is wrong with either)."""
    problems = meta_problems(meta)
    if problems:
        raise DataError("; ".join(problems))
    return choose_views([v["q"] for v in meta["views"]], inputs, targets,
                        view_rng(seed, epoch, key), pretrain=pretrain,
                        targets_from=targets_from)


def decode_sample(members: dict[str, bytes], views: list[int],
                  size: tuple[int, int] | None = None, with_plucker: bool = False,
                  meta: dict | None = None, read=None, rgb: str = "stored") -> dict:
    """The tensors of the chosen views of one shard sample (see the module docstring);
    `meta` is the parsed meta.json when the caller has it already; `read(i, kind)`
    gives a view's array as `contract.decode` does (default: decoded from
    `members`); `rgb`: see `RGB` (the mask applied after resizing, as nearest)."""
    meta = meta if meta is not None else json.loads(members[META])
    read = read or (lambda i, kind: decode(members, i, kind))
    first = meta["views"][views[0]]
    h, w = size or (first["height"], first["width"])
    n = len(views)
    # decoded straight into the output buffers: copies dominate the cost at 512 px
    rgb_out = np.empty((n, 3, h, w), np.uint8)
    depth = np.empty((n, 1, h, w), np.float32)
    fg = np.empty((n, 1, h, w), bool)
    part = np.empty((n, 1, h, w), bool)
    c2w, intr, q, rays = [], [], [], []
    for k, i in enumerate(views):
        record = meta["views"][i]
        cam = Camera.from_record(record).scaled(w, h)
        rgb_out[k] = _resize(read(i, "rgb"), (h, w), False).transpose(2, 0, 1)
        depth[k, 0] = _resize(read(i, "depth"), (h, w), True)
        np.greater(_resize(read(i, "fg"), (h, w), True), 0, out=fg[k, 0])
        np.greater(_resize(read(i, "part"), (h, w), True), 0, out=part[k, 0])
        if rgb == "fg_on_white":
            rgb_out[k][:, ~fg[k, 0]] = 255
        c2w.append(cam.c2w)
        intr.append(cam.fxfycxcy)
        q.append(record["q"])
        if with_plucker:
            rays.append(plucker(cam))
    joint = meta["target_joint"]
    out = {
        "key": meta["key"],
        "rgb": torch.from_numpy(rgb_out),
        "depth": torch.from_numpy(depth),
        "fg": torch.from_numpy(fg),
        "part": torch.from_numpy(part),
        "c2w": torch.tensor(np.stack(c2w), dtype=torch.float32),
        "fxfycxcy": torch.tensor(intr, dtype=torch.float32),
        "q": torch.tensor(q, dtype=torch.float32),
    }
    if joint is not None:                      # static samples carry no joint
        out["joint"] = {"type": joint["type"],
                        "axis": torch.tensor(joint["axis"], dtype=torch.float32),
                        "origin": torch.tensor(joint["origin"], dtype=torch.float32),
                        "lower": torch.tensor(joint["lower"], dtype=torch.float32),
                        "upper": torch.tensor(joint["upper"], dtype=torch.float32)}
    if with_plucker:
        out["plucker"] = torch.from_numpy(np.stack(rays)).permute(0, 3, 1, 2).contiguous()
    return out
