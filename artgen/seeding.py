"""Seeds: every random choice derives from one recorded seed through named children.

``seed_sequence(run_seed, "object-id", "joint_0", 3)`` is the SeedSequence of variant 3
of that object's joint_0: names become stable 32-bit integers (CRC32 of UTF-8), so the
same path always gives the same stream, on any machine and Python version.
"""
from __future__ import annotations

import zlib

import numpy as np


def _key(part: str | int) -> int:
    if isinstance(part, (int, np.integer)) and not isinstance(part, bool):
        return int(part)
    return zlib.crc32(str(part).encode("utf-8"))


def seed_sequence(seed: int, *path: str | int) -> np.random.SeedSequence:
    """The SeedSequence of the node `path` below the root `seed`."""
    return np.random.SeedSequence(int(seed), spawn_key=tuple(_key(p) for p in path))


def rng(seed: int, *path: str | int) -> np.random.Generator:
    return np.random.default_rng(seed_sequence(seed, *path))
