"""What a finished build holds (`artgen shards stats`), and the figures a trainer asks
for before training on it: per split, samples, objects and categories, joint types,
the histogram of joint states over every view, RGB mean and standard deviation per
channel (over foreground and background, in [0, 1], as a normalization layer takes
them) and the range of planar depth over surfaces. Images are decoded for the RGB
and depth figures: `max_samples` bounds the samples read per split (the first ones of
the index), None reads them all.
"""
from __future__ import annotations

from collections import Counter
from pathlib import Path

import numpy as np

from artgen.contract import decode
from artgen.errors import DataError
from artgen.shards.folder import open_build
from artgen.shards.tar import iter_shard

Q_BINS = 10                 # joint-state histogram bins over [0, 1]


class _Split:
    """Running sums of one split."""

    def __init__(self):
        self.samples = self.views = 0
        self.objects: set[str] = set()
        self.categories: Counter = Counter()
        self.joint_types: Counter = Counter()
        self.q = np.zeros(Q_BINS, np.int64)
        self.pixels, self.rgb, self.rgb2 = 0, np.zeros(3), np.zeros(3)
        self.depth = [np.inf, -np.inf]
        self.read = 0

    def add_entry(self, entry, category: str) -> None:
        self.samples += 1
        self.views += entry.views
        if entry.object not in self.objects:
            self.categories[category or "?"] += 1
        self.objects.add(entry.object)

    def add_sample(self, meta: dict, members: dict[str, bytes]) -> None:
        self.read += 1
        joint = meta["target_joint"]
        self.joint_types[joint["type"] if joint else "static"] += 1
        qs = np.array([v["q"] for v in meta["views"]])
        self.q += np.histogram(qs, Q_BINS, (0.0, 1.0))[0]
        for i in range(len(meta["views"])):
            rgb = decode(members, i, "rgb").reshape(-1, 3) / 255.0
            self.pixels += len(rgb)
            self.rgb += rgb.sum(0)
            self.rgb2 += (rgb ** 2).sum(0)
            depth = decode(members, i, "depth")
            hit = depth[depth > 0]
            if hit.size:
                self.depth = [min(self.depth[0], float(hit.min())),
                              max(self.depth[1], float(hit.max()))]

    def record(self) -> dict:
        mean = self.rgb / max(self.pixels, 1)
        std = np.sqrt(np.maximum(self.rgb2 / max(self.pixels, 1) - mean ** 2, 0))
        return {"samples": self.samples, "views": self.views, "objects": len(self.objects),
                "categories": dict(sorted(self.categories.items())),
                "samples_read": self.read, "joint_types": dict(sorted(self.joint_types.items())),
                "q_histogram": self.q.tolist(), "rgb_mean": mean.round(5).tolist(),
                "rgb_std": std.round(5).tolist(),
                "depth_range": self.depth if np.isfinite(self.depth[0]) else None}


def stats(folder: str | Path, max_samples: int | None = None) -> dict:
    """What a build holds: the totals, failures by stage, and per split the figures
    of the module docstring (`q_histogram`: views per tenth of [0, 1])."""
    build = open_build(folder)
    index = build.require().index()
    # a half-built folder (its first shards indexed, no manifest yet) has stats too
    manifest = build.manifest() if build.manifest_path.is_file() else None
    failures = build.failures()
    objects = {o["name"]: o for o in manifest.objects} if manifest else {}
    per_split: dict[str, _Split] = {}
    wanted: dict[str, set[str]] = {}            # shard -> the keys read from it
    taken: Counter = Counter()
    for e in index:
        per_split.setdefault(e.split, _Split()).add_entry(
            e, objects.get(e.object, {}).get("category", "?"))
        if max_samples is None or taken[e.split] < max_samples:
            taken[e.split] += 1
            wanted.setdefault(e.shard, set()).add(e.key)
    split_of = {e.key: e.split for e in index}
    for shard, keys in sorted(wanted.items()):
        url = str(build.shard_path(shard))
        for key, meta, members in iter_shard(url, lambda k, m: k in keys):
            try:
                per_split[split_of[key]].add_sample(meta, members)
            except (KeyError, TypeError, ValueError, DataError) as exc:
                raise DataError(f"{url}: sample {key} cannot be read ({type(exc).__name__}: "
                                f"{exc}); `artgen shards verify` lists what is wrong") \
                    from None
    files = {} if manifest else build.shard_files()
    shards = manifest.shards if manifest else {
        name: {"bytes": files.get(name, 0)} for name in sorted({e.shard for e in index})}
    size = sum(s["bytes"] for s in shards.values())
    return {
        "samples": len(index), "views": sum(e.views for e in index),
        "shards": len(shards), "bytes": size,
        "bytes_per_sample": size / len(index) if index else 0,
        "splits": {k: v.record() for k, v in sorted(per_split.items())},
        "failures": dict(Counter(f.stage for f in failures)),
        "complete": bool(manifest and manifest.complete),
    }
