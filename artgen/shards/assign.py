"""Assignment: which shards each reader reads, and which reader a DataLoader worker
plays.

Readers are DDP ranks x DataLoader workers (reader ``rank * workers + worker``). With at
least as many shards as readers each reader reads whole shards (every n-th of the
epoch's order); with fewer, every reader reads every shard and keeps every n-th sample.
This is webdataset's `split_by_node` and `split_by_worker` in one, done on the epoch's
shard order so that the samples a reader holds can be counted from the index alone.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Mapping

from artgen.errors import UsageError
from artgen.shards.balance import resume_point


def ddp_identity() -> tuple[int, int]:
    """(rank, world size) of this process: from torch.distributed when initialized,
    else from the RANK/WORLD_SIZE environment torchrun sets, else (0, 1)."""
    import torch.distributed as dist
    if dist.is_available() and dist.is_initialized():
        return dist.get_rank(), dist.get_world_size()
    return int(os.environ.get("RANK", 0)), int(os.environ.get("WORLD_SIZE", 1))


def check_rank(rank, world_size) -> None:
    """A UsageError unless `rank` lies in a world of `world_size` >= 1."""
    if not (isinstance(world_size, int) and isinstance(rank, int)
            and world_size >= 1 and 0 <= rank < world_size):
        raise UsageError(f"rank {rank!r} of world_size {world_size!r}: need "
                         "a whole world_size >= 1 and 0 <= rank < world_size")


@dataclass(frozen=True)
class Assignment:
    """What one reader reads: these shards, keeping the samples at `offset`, `offset +
    stride`, ... of them (counted over the samples the loader keeps)."""
    urls: list[str]
    stride: int = 1
    offset: int = 0

    def held(self, counts: Mapping[str, int]) -> int:
        """How many samples this reader reads, from each shard's sample count."""
        return len(range(self.offset, sum(counts[u] for u in self.urls), self.stride))


def assign(ordered: list[str], reader: int, readers: int) -> Assignment:
    """Reader `reader`'s share of the epoch's shard order `ordered`."""
    if len(ordered) >= readers:
        return Assignment(ordered[reader::readers])
    return Assignment(list(ordered), readers, reader)


def worker_part(rank: int, worker: int, workers: int, consumed: int, shares: list[int],
                batch_size: int, drop_last: bool) -> tuple[int, int]:
    """(the reader DataLoader worker `worker` of `rank` plays, the samples it skips)
    when the rank's DataLoader already delivered `consumed` samples of the epoch;
    `shares`: every reader's deliveries this epoch. Resumed mid-epoch, worker w plays
    the part of the worker the next batch would have come from, plus w: the DataLoader
    asks worker 0 first, so the rest of the epoch comes in the order of the
    uninterrupted run, and a later resume of the same epoch counts from its start.
    (Unresumed, or with one worker, worker w plays reader ``rank * workers + w`` and
    skips `consumed`; the loader does not count shares for that.)"""
    first = rank * workers
    done, nxt = resume_point(shares[first:first + workers], consumed, batch_size, drop_last)
    plays = (nxt + worker) % workers
    return first + plays, done[plays]
