"""Equal work per DDP rank: how many samples each reader delivers in an epoch.

Readers are DDP ranks x DataLoader workers (reader ``rank * workers + worker``). Shards
are dealt whole to readers, so their sample counts differ, and a plain DDP loop whose
ranks see different numbers of batches hangs in its all-reduce. Every rank therefore
delivers the same number of samples, T, as ``torch.utils.data.DistributedSampler``
does: ``pad`` (the default, DistributedSampler's ``drop_last=False``) takes T from the
fullest rank and repeats samples on the others, so every sample is seen at least
once; ``drop`` takes T from the emptiest rank and leaves the other ranks' tails for
that epoch (the shard order changes every epoch, so different samples are left).
"""
from __future__ import annotations

import tarfile
from pathlib import Path
from typing import Sequence

from artgen.errors import DataError, UsageError

BALANCE = ("pad", "drop")


def rank_quotas(held: Sequence[int], world: int, workers: int, balance: str = "pad",
                shards: int = 0) -> list[int]:
    """`quotas` of readers that hold `held` samples (``world * workers`` of them), with
    a DataError when padding would leave a rank nothing to repeat (`shards`: how many
    shards the samples are in, for the message)."""
    ranks = [sum(held[r:r + workers]) for r in range(0, len(held), workers)]
    if min(ranks) == 0 and max(ranks) > 0 and balance == "pad":
        raise DataError(f"{sum(ranks)} samples in {shards} shards cannot be shared over "
                        f"{world} ranks x {workers} workers: a rank would have none to "
                        "repeat (use fewer ranks, or smaller shards)")
    return quotas(held, workers, balance)


def quotas(counts: Sequence[int], workers: int, balance: str = "pad") -> list[int]:
    """Per reader, how many samples it delivers, from what each reader holds
    (`counts`, ``world * workers`` of them): every rank's quotas add up to the same
    T. Padding goes to the readers of a rank that hold samples (fewest first; a
    reader repeats its own), dropping takes from those that hold most."""
    if balance not in BALANCE:
        raise UsageError(f"balance '{balance}': expected one of {', '.join(BALANCE)}")
    ranks = [list(counts[r:r + workers]) for r in range(0, len(counts), workers)]
    totals = [sum(r) for r in ranks]
    target = max(totals) if balance == "pad" else min(totals)
    out = []
    for rank, total in zip(ranks, totals):
        quota, gap = list(rank), target - total
        while gap > 0:                 # pad: spread the repeats over readers with samples
            holders = [i for i, c in enumerate(rank) if c > 0]
            if not holders:
                break                  # a rank with nothing to repeat (no samples at all)
            for i in sorted(holders, key=lambda i: (quota[i], i)):
                if gap == 0:
                    break
                quota[i] += 1
                gap -= 1
        while gap < 0:                 # drop: take from the fullest readers
            i = max(range(len(quota)), key=lambda i: (quota[i], -i))
            quota[i] -= 1
            gap += 1
        out += quota
    return out


def resume_point(counts: Sequence[int], consumed: int, batch_size: int = 1,
                 drop_last: bool = True) -> tuple[list[int], int]:
    """(samples each DataLoader worker had delivered, the worker the next batch comes
    from) when `consumed` samples came out of the loader. torch's DataLoader over an
    IterableDataset takes whole batches from its workers in turn (worker 0, 1, ...,
    again 0), skipping a worker once it has run out; each worker batches its own
    samples (`counts`), ``drop_last`` dropping its partial last batch. A `consumed`
    inside a batch ends in that batch, whose worker is then the next."""
    full = [c // batch_size for c in counts]
    sizes = [[batch_size] * n + ([c % batch_size] if not drop_last and c % batch_size
                                 else []) for n, c in zip(full, counts)]
    order = [(w, batches[r]) for r in range(max(map(len, sizes), default=0))
             for w, batches in enumerate(sizes) if r < len(batches)]
    out, left = [0] * len(counts), consumed
    for w, size in order:
        if left == 0:
            return out, w
        take = min(size, left)
        out[w] += take
        left -= take
        if take < size:
            return out, w
    return out, 0


def exactly(items, count: int, again):
    """The first `count` of `items`; when there are fewer, made up by `again()`, a
    fresh reading of the same samples, from its start (nothing is held in memory for
    it)."""
    n = 0
    for item in items:
        if n == count:
            return
        n += 1
        yield item
    while n < count:
        before = n
        for item in again():
            if n == count:
                return
            n += 1
            yield item
        if n == before:          # nothing readable to repeat
            return


def shard_counts(urls: Sequence[str], keys: set[str] | None = None) -> list[int]:
    """The number of samples in each of local shard files (tar headers only: no
    member is read), counting only `keys` when given. A URL that is not a local file
    cannot be counted ahead of reading: balancing ranks needs a build folder or local
    shards, said in a UsageError."""
    out = []
    for url in urls:
        path = Path(url)
        if not path.is_file():
            raise UsageError(f"{url}: equal samples per DDP rank needs each shard's sample "
                             "count: give a build folder (its index has them) or local "
                             "shard files")
        with tarfile.open(path) as tar:
            found = {m.name.split("/")[-1].split(".", 1)[0] for m in tar if m.isfile()}
        out.append(len(found if keys is None else found & keys))
    return out
