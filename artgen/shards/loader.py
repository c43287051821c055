"""The loader trainers import: a torch IterableDataset of LARM samples from shards.

Each shard sample (one variant, all its views) becomes one training sample: `inputs`
views at q=0, `inputs` views at q=1 and `targets` other views, decoded (only the views
chosen), resized and stacked as tensors::

    rgb       (V, 3, H, W) uint8, sRGB                V = 2 * inputs + targets, in order
    depth     (V, 1, H, W) float32, planar, normalized units, 0 = no surface
    fg, part  (V, 1, H, W) bool
    c2w       (V, 4, 4)    float32, OpenCV axes
    fxfycxcy  (V, 4)       float32, pixels of the output size
    q         (V,)         float32
    plucker   (V, 6, H, W) float32 (d, o x d), when asked for
    joint     dict: type (str), axis (3,), origin (3,), lower, upper (absent when static)
    key       str

``mode="pretrain"`` (static objects, the paper's first stage) takes `inputs` + `targets`
views of any state instead.

Shards stream through webdataset (local paths or any URL it opens). `LarmShards` is
a composition of stages in this folder, each a module of its own, as webdataset's
are: the epoch's shard order (`shuffle.shard_order`) shared out among DDP ranks and
DataLoader workers (`assign`: whole shards when there are at least as many shards as
readers, otherwise every reader reads every shard and keeps every n-th sample), the
reading of what a reader keeps (`read`), a seeded buffer shuffling samples across the
shards a reader reads (`shuffle.shuffled`), the same number of samples on every DDP
rank (`balance`: padded by repeats, or cut; apart from those repeats no sample comes
twice within an epoch across ranks) and the decoding of the chosen views (`decode`).
Nothing model-specific (depth scaling, normalization, uint8 to float, which is cheaper
on the GPU) happens here.
"""
from __future__ import annotations

import itertools
import logging
from pathlib import Path
from typing import Sequence

import numpy as np
from torch.utils.data import IterableDataset, get_worker_info

from artgen.errors import DataError, UsageError
from artgen.shards.assign import Assignment, assign, check_rank, ddp_identity, worker_part
from artgen.shards.balance import BALANCE, exactly, rank_quotas, shard_counts
from artgen.shards.decode import RGB, TARGETS_FROM, decode_sample, views_for
from artgen.shards.folder import BuildFolder, names_a_build, open_build
from artgen.shards.read import read_items
from artgen.shards.shuffle import buffer_seed, shard_order, shuffled

ON_ERROR = ("raise", "skip")
log = logging.getLogger(__name__)


_warned: set[str] = set()


def _warn_if_incomplete(build: BuildFolder) -> None:
    """Say once per folder that a build is unfinished (its samples are read as they
    are; `artgen shards verify` says what is missing)."""
    where = build.where
    if where in _warned:
        return
    try:
        manifest = build.manifest()
        why = None if manifest.complete else (f"{manifest.missing} of its {manifest.planned} "
                                               "planned samples are missing")
    except DataError:
        why = f"it has no readable {build.MANIFEST}"
    if why:
        _warned.add(where)
        log.warning("%s: reading an incomplete build (%s); run the build again to finish "
                    "it", build.where, why)


#: samples (their chosen views, still encoded) the shuffle buffer holds per reader
SHUFFLE_BUFFER = 256


class _Shared:
    """The epoch, the samples already consumed of it and the DataLoader's batch size
    and drop_last, in memory that DataLoader workers share with the process that made
    the dataset, so `set_epoch` reaches persistent workers too (a plain attribute is
    copied into each worker once). A pickled copy for anything but starting a worker
    process is a plain copy."""

    def __init__(self, epoch: int = 0, skip: int = 0):
        import multiprocessing as mp
        self.values = mp.RawArray("q", [epoch, skip, 1, 1])

    def __getstate__(self):
        from multiprocessing.context import get_spawning_popen
        return {"values": self.values if get_spawning_popen() is not None
                else list(self.values)}

    def __setstate__(self, state):
        self.values = state["values"]


class LarmShards(IterableDataset):
    """LARM samples streamed from shards (see the module docstring).

    `source` is a build folder or a build's storage URL (``s3://bucket/build``: its
    `split` is read from the index, the shards streamed from the URL) or a list of
    shard paths/URLs; `keys` keeps only those samples. `size` is (H, W) or an int; None
    keeps the stored size. Call :meth:`set_epoch` each epoch (it reaches DataLoader
    workers, persistent ones included); ``resume(epoch, consumed, batch_size=,
    drop_last=)`` skips what a run already consumed of that epoch (``consumed``: samples
    this rank's DataLoader delivered, in batches of the DataLoader's `batch_size`): the
    rest of the epoch is exactly the samples not yet seen, in the order the
    uninterrupted run would have delivered them (with DataLoader workers the skip
    follows how the DataLoader takes batches from them, so it needs each shard's sample
    count: a build folder or local shards). The DDP rank is taken when the dataset is
    made (DataLoader workers do not see the process group); pass `rank` and
    `world_size` to set it yourself.

    Shuffling (`shuffle`, on by default; off for evaluation): the shard order per epoch,
    then a buffer of `shuffle_buffer` samples per reader across the shards it reads,
    seeded from `seed`, the epoch and the reader, so a batch mixes objects about as a
    uniform draw does instead of holding the variants of one object-joint. The buffer
    keeps each sample's chosen views encoded (PNG/EXR bytes: about 0.4 MB per sample of
    7 views at 256 px, 1.3 MB at 512), decoded only when the sample is delivered; a
    DataLoader worker is a reader with its own buffer.

    Every DDP rank delivers the same number of samples per epoch (`balance`: ``pad``
    repeats samples on the ranks that have fewer, as DistributedSampler does by
    default; ``drop`` ends every rank at the emptiest rank's count), so a plain
    ``for batch in loader`` DDP loop never waits on a rank that has finished. A
    skipped sample (``on_error="skip"``) is made up by a repeat. Counting needs a
    build folder or local shard files when `world_size` > 1.

    A shard that is empty, cut short or corrupt, and a sample whose metadata or members
    cannot be used, raise a DataError naming the shard and the sample
    (``on_error="raise"``, the default), or are skipped with a logged warning and
    counted in `skipped` (``on_error="skip"``; with DataLoader workers each worker
    process counts its own).
    """

    def __init__(self, source: str | Path | Sequence[str], split: str = "train",
                 inputs: int = 3, targets: int = 1, size: int | tuple[int, int] | None = None,
                 with_plucker: bool = False, shuffle: bool = True, seed: int = 0,
                 epoch: int = 0, rank: int | None = None, world_size: int | None = None,
                 mode: str = "larm", keys: Sequence[str] | None = None,
                 on_error: str = "raise", shuffle_buffer: int = SHUFFLE_BUFFER,
                 balance: str = "pad", rgb: str = "stored", targets_from: str = "others"):
        self.keys = set(keys) if keys else None       # the samples read (None: all)
        self.counts: dict[str, int] | None = None     # samples per shard, when known
        if names_a_build(source):
            build = open_build(source)
            counts, self.keys = build.indexed(split, self.keys)    # what the index names
            self.counts = {str(build.shard_path(name)): n for name, n in counts.items()}
            self.urls = list(self.counts)
            _warn_if_incomplete(build)
        else:
            self.urls = [str(u) for u in ([source] if isinstance(source, (str, Path))
                                          else source)]
        if not self.urls:
            raise DataError("no shards to read")
        if mode not in ("larm", "pretrain"):
            raise UsageError(f"mode '{mode}': expected 'larm' or 'pretrain'")
        if on_error not in ON_ERROR:
            raise UsageError(f"on_error '{on_error}': expected one of {', '.join(ON_ERROR)}")
        if rgb not in RGB:
            raise UsageError(f"rgb '{rgb}': expected one of {', '.join(RGB)}")
        if targets_from not in TARGETS_FROM:
            raise UsageError(f"targets_from '{targets_from}': expected one of "
                             f"{', '.join(TARGETS_FROM)}")
        self.rgb, self.targets_from = rgb, targets_from
        if balance not in BALANCE:
            raise UsageError(f"balance '{balance}': expected one of {', '.join(BALANCE)}")
        if isinstance(shuffle_buffer, bool) or not isinstance(shuffle_buffer, int) \
                or shuffle_buffer < 1:
            raise UsageError(f"shuffle_buffer {shuffle_buffer!r}: expected a whole number >= 1")
        self.on_error, self.skipped = on_error, 0
        self.mode = mode
        self.inputs, self.targets = inputs, targets
        self.size = (size, size) if isinstance(size, int) else size
        self.with_plucker = with_plucker
        self.shuffle, self.seed, self.shuffle_buffer = shuffle, seed, shuffle_buffer
        self.balance = balance
        self._shared = _Shared(epoch, 0)
        ddp = ddp_identity()
        self.rank = ddp[0] if rank is None else rank
        self.world_size = ddp[1] if world_size is None else world_size
        check_rank(self.rank, self.world_size)

    @property
    def epoch(self) -> int:
        return int(self._shared.values[0])

    @property
    def skip(self) -> int:
        """Samples of this epoch this rank already consumed (see :meth:`resume`)."""
        return int(self._shared.values[1])

    def set_epoch(self, epoch: int) -> None:
        self._check("epoch", epoch)
        self._shared.values[:2] = [epoch, 0]

    def resume(self, epoch: int, consumed: int, *, batch_size: int, drop_last: bool) -> None:
        """Start `epoch` after the `consumed` samples this rank's DataLoader (of
        `batch_size` and `drop_last`, as it was made) already delivered of it. Both are
        required: with DataLoader workers the samples to skip depend on them, and a
        default would skip the wrong ones without a word."""
        for name, value, lo in (("epoch", epoch, 0), ("consumed", consumed, 0),
                                ("batch_size", batch_size, 1)):
            self._check(name, value, lo)
        self._shared.values[:] = [epoch, consumed, batch_size, int(bool(drop_last))]

    @staticmethod
    def _check(name: str, value, lo: int = 0) -> None:
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) \
                or not lo <= value < 2 ** 63:
            raise UsageError(f"{name} {value!r}: expected a whole number in [{lo}, 2**63)")

    def assignment(self, reader: int, readers: int) -> Assignment:
        """What reader `reader` of `readers` reads this epoch."""
        order = shard_order(self.urls, self.seed, self.epoch) if self.shuffle else self.urls
        return assign(order, reader, readers)

    def _held(self, readers: int) -> list[int]:
        """How many samples each reader reads this epoch (from the shard counts)."""
        if self.counts is None:
            self.counts = dict(zip(self.urls, shard_counts(self.urls, self.keys)))
        return [self.assignment(r, readers).held(self.counts) for r in range(readers)]

    def __iter__(self):
        info = get_worker_info()
        workers, worker = (info.num_workers, info.id) if info is not None else (1, 0)
        readers = self.world_size * workers
        shares = None if self.world_size == 1 else rank_quotas(
            self._held(readers), self.world_size, workers, self.balance, len(self.urls))
        if self.skip and workers > 1:
            reader, to_skip = worker_part(
                self.rank, worker, workers, self.skip, shares or self._held(readers),
                int(self._shared.values[2]), bool(self._shared.values[3]))
        else:
            reader, to_skip = self.rank * workers + worker, self.skip
        mine = self.assignment(reader, readers)
        items = self._read(mine)
        if self.shuffle:
            items = shuffled(items, self.shuffle_buffer,
                             buffer_seed(self.seed, self.epoch, reader))
        if shares is not None:
            items = exactly(items, shares[reader], lambda: self._read(mine))
        for url, key, meta, members, views in itertools.islice(items, to_skip, None):
            try:
                yield decode_sample(members, views, self.size, self.with_plucker, meta,
                                    rgb=self.rgb)
            except Exception as exc:  # noqa: BLE001 - a member that will not decode
                self._bad(f"{url}: sample {key}: {type(exc).__name__}: {exc}", exc)

    def _read(self, mine: Assignment):
        """The samples `mine` keeps, with their views chosen for this epoch."""
        def choose(key: str, meta: dict) -> list[int]:
            return views_for(key, meta, self.inputs, self.targets, self.seed, self.epoch,
                             pretrain=self.mode == "pretrain",
                             targets_from=self.targets_from)
        return read_items(mine, choose, self._bad, self.keys)

    def _bad(self, message: str, exc: Exception) -> None:
        """Raise a DataError with `message`, or count and log the skip (`on_error`)."""
        if self.on_error == "raise":
            raise DataError(message) from exc
        self.skipped += 1
        log.warning("skipped %s", message)
