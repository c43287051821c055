"""Shuffling: the shard order of an epoch, and a seeded buffer over the samples a
reader reads.

Both draw from the loader's seed and the epoch only (the buffer also from the reader),
so an epoch is the same on every run and on every rank; the buffer is webdataset's own
(`webdataset.filters.shuffle`), filled to its size before it gives anything out.
"""
from __future__ import annotations

import zlib
from typing import Iterable, Iterator, TypeVar

import numpy as np

T = TypeVar("T")


def shard_order(urls: list[str], seed: int, epoch: int) -> list[str]:
    """`urls` in the order of `epoch` (a new list)."""
    order = list(urls)
    np.random.default_rng([seed, epoch, zlib.crc32(b"shards")]).shuffle(order)
    return order


def buffer_seed(seed: int, epoch: int, reader: int) -> int:
    """The seed of reader `reader`'s sample buffer in `epoch`."""
    return int(np.random.SeedSequence([seed, epoch, reader, 0x5B0F]).generate_state(1)[0])


def shuffled(items: Iterable[T], size: int, seed: int) -> Iterator[T]:
    """`items` through a shuffle buffer of `size`, seeded by `seed`; as they are when
    `size` is 1."""
    if size <= 1:
        return iter(items)
    from webdataset.filters import shuffle
    return shuffle(size, size, seed=seed)(iter(items))
