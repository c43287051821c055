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

Shards stream through webdataset (local paths or any URL it opens). Per epoch the
shard list is shuffled from `seed` and `epoch`, then shared out among DDP ranks and
DataLoader workers: whole shards when there are at least as many shards as readers,
otherwise every reader reads every shard and keeps every n-th sample; a seeded buffer
then shuffles samples across the shards a reader reads. Every DDP rank delivers the
same number of samples (padded by repeats, or cut: `balance`); apart from those
repeats no sample comes twice within an epoch across ranks. Nothing model-specific (depth scaling,
normalization, uint8 to float, which is cheaper on the GPU) happens here.
"""
from __future__ import annotations

import json
import logging
import os
import zlib
from pathlib import Path
from typing import Sequence

import numpy as np
import torch
from torch.utils.data import IterableDataset, get_worker_info

from artgen.cameras import Camera, plucker
from artgen.contract import META, decode, meta_problems, view_members
from artgen.errors import DataError, UsageError
from artgen.shards.balance import BALANCE, quotas, resume_point, shard_counts
from artgen.shards.folder import BuildFolder
from artgen.shards.tar import ShardError, iter_shard

ON_ERROR = ("raise", "skip")
log = logging.getLogger(__name__)


def ddp_identity() -> tuple[int, int]:
    """(rank, world size) of this process: from torch.distributed when initialized,
    else from the RANK/WORLD_SIZE environment torchrun sets, else (0, 1)."""
    import torch.distributed as dist
    if dist.is_available() and dist.is_initialized():
        return dist.get_rank(), dist.get_world_size()
    return int(os.environ.get("RANK", 0)), int(os.environ.get("WORLD_SIZE", 1))


def choose_views(qs: Sequence[float], inputs: int, targets: int,
                 rng: np.random.Generator, pretrain: bool = False) -> list[int]:
    """`inputs` views at q=0, `inputs` at q=1, then `targets` from the rest; with
    `pretrain` (static objects, the paper's first stage) `inputs` views then `targets`,
    any state."""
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
    rest = np.setdiff1d(np.arange(len(qs)), np.concatenate([a, b]))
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


def decode_sample(members: dict[str, bytes], views: list[int],
                  size: tuple[int, int] | None = None, with_plucker: bool = False,
                  meta: dict | None = None, read=None) -> dict:
    """The tensors of the chosen views of one shard sample (see the module docstring);
    `meta` is the parsed meta.json when the caller has it already; `read(i, kind)`
    gives a view's array as `contract.decode` does (default: decoded from
    `members`)."""
    meta = meta if meta is not None else json.loads(members[META])
    read = read or (lambda i, kind: decode(members, i, kind))
    first = meta["views"][views[0]]
    h, w = size or (first["height"], first["width"])
    n = len(views)
    # decoded straight into the output buffers: copies dominate the cost at 512 px
    rgb = np.empty((n, 3, h, w), np.uint8)
    depth = np.empty((n, 1, h, w), np.float32)
    fg = np.empty((n, 1, h, w), bool)
    part = np.empty((n, 1, h, w), bool)
    c2w, intr, q, rays = [], [], [], []
    for k, i in enumerate(views):
        record = meta["views"][i]
        cam = Camera.from_record(record).scaled(w, h)
        rgb[k] = _resize(read(i, "rgb"), (h, w), False).transpose(2, 0, 1)
        depth[k, 0] = _resize(read(i, "depth"), (h, w), True)
        np.greater(_resize(read(i, "fg"), (h, w), True), 0, out=fg[k, 0])
        np.greater(_resize(read(i, "part"), (h, w), True), 0, out=part[k, 0])
        c2w.append(cam.c2w)
        intr.append(cam.fxfycxcy)
        q.append(record["q"])
        if with_plucker:
            rays.append(plucker(cam))
    joint = meta["target_joint"]
    out = {
        "key": meta["key"],
        "rgb": torch.from_numpy(rgb),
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


_warned: set[str] = set()


def _warn_if_incomplete(build: BuildFolder) -> None:
    """Say once per folder that a build is unfinished (its samples are read as they
    are; `artgen shards verify` says what is missing)."""
    where = str(build.path.resolve())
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
                    "it", build.path, why)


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

    `source` is a build folder (its `split` is read from the index) or a list of shard
    paths/URLs; `keys` keeps only those samples. `size` is (H, W) or an int; None
    keeps the stored size. Call :meth:`set_epoch` each epoch (it reaches DataLoader
    workers, persistent ones included); ``resume(epoch, consumed, batch_size,
    drop_last)`` skips what a run already consumed of that epoch (``consumed``: samples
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
                 balance: str = "pad"):
        self.keys = set(keys) if keys else None
        self.counts: dict[str, int] | None = None     # samples per shard, when known
        if isinstance(source, (str, Path)) and Path(source).is_dir():
            build = BuildFolder(source)
            self.counts = {str(build.shard_path(name)): n
                           for name, n in build.shard_counts(split, self.keys).items()}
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
        if not (isinstance(self.world_size, int) and isinstance(self.rank, int)
                and self.world_size >= 1 and 0 <= self.rank < self.world_size):
            raise UsageError(f"rank {self.rank!r} of world_size {self.world_size!r}: need "
                             "a whole world_size >= 1 and 0 <= rank < world_size")

    @property
    def epoch(self) -> int:
        return int(self._shared.values[0])

    @property
    def skip(self) -> int:
        """Samples of this epoch this rank already consumed (see :meth:`resume`)."""
        return int(self._shared.values[1])

    def set_epoch(self, epoch: int) -> None:
        self.resume(epoch, 0)

    def resume(self, epoch: int, consumed: int, batch_size: int = 1,
               drop_last: bool = True) -> None:
        """Start `epoch` after the `consumed` samples this rank's DataLoader (of
        `batch_size` and `drop_last`) already delivered of it."""
        for name, value, lo in (("epoch", epoch, 0), ("consumed", consumed, 0),
                                ("batch_size", batch_size, 1)):
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) \
                    or not lo <= value < 2 ** 63:
                raise UsageError(f"{name} {value!r}: expected a whole number in "
                                 f"[{lo}, 2**63)")
        self._shared.values[:] = [epoch, consumed, batch_size, int(bool(drop_last))]

    def _rng(self, *names) -> np.random.Generator:
        return np.random.default_rng([self.seed, self.epoch,
                                      *[zlib.crc32(str(n).encode()) for n in names]])

    def _plan(self, reader: int, readers: int) -> tuple[list[str], int, int]:
        """This reader's shards and its (stride, offset) over their samples."""
        urls = list(self.urls)
        if self.shuffle:
            self._rng("shards").shuffle(urls)
        if len(urls) >= readers:
            return urls[reader::readers], 1, 0
        return urls, readers, reader

    def _held(self, readers: int) -> list[int]:
        """How many samples each reader reads this epoch (from the shard counts)."""
        if self.counts is None:
            self.counts = dict(zip(self.urls, shard_counts(self.urls, self.keys)))
        held = []
        for r in range(readers):
            urls, stride, offset = self._plan(r, readers)
            total = sum(self.counts[u] for u in urls)
            held.append(len(range(offset, total, stride)))
        return held

    def _quotas(self, workers: int) -> list[int] | None:
        """How many samples each reader delivers this epoch (None: one rank, each
        reader as many as it reads)."""
        if self.world_size == 1:
            return None
        readers = self.world_size * workers
        held = self._held(readers)
        ranks = [sum(held[r:r + workers]) for r in range(0, readers, workers)]
        if min(ranks) == 0 and max(ranks) > 0 and self.balance == "pad":
            raise DataError(f"{sum(ranks)} samples in {len(self.urls)} shards cannot be "
                            f"shared over {self.world_size} ranks x {workers} workers: a "
                            "rank would have none to repeat (use fewer ranks, or smaller "
                            "shards)")
        return quotas(held, workers, self.balance)

    def _resumed(self, worker: int, workers: int, shares: list[int] | None
                 ) -> tuple[int, int]:
        """(the reader this DataLoader worker plays, the samples it skips). Resumed
        mid-epoch, worker w plays the part of the worker the next batch would have
        come from, plus w: the DataLoader asks worker 0 first, so the rest of the epoch
        comes in the order of the uninterrupted run, and a later resume of the same
        epoch counts from its start again. `shares`: the readers' quotas (None: one
        rank, each reads what it holds)."""
        first = self.rank * workers
        if self.skip == 0 or workers == 1:
            return first + worker, self.skip
        shares = shares or self._held(self.world_size * workers)
        batch, drop_last = int(self._shared.values[2]), bool(self._shared.values[3])
        done, nxt = resume_point(shares[first:first + workers], self.skip, batch, drop_last)
        plays = (nxt + worker) % workers
        return first + plays, done[plays]

    def __iter__(self):
        info = get_worker_info()
        workers, worker = (info.num_workers, info.id) if info is not None else (1, 0)
        readers = self.world_size * workers
        shares = self._quotas(workers)
        reader, to_skip = self._resumed(worker, workers, shares)
        urls, stride, offset = self._plan(reader, readers)
        items = self._read(urls, stride, offset)
        if self.shuffle and self.shuffle_buffer > 1:
            from webdataset.filters import shuffle
            seed = int(np.random.SeedSequence([self.seed, self.epoch, reader, 0x5B0F])
                       .generate_state(1)[0])
            items = shuffle(self.shuffle_buffer, self.shuffle_buffer, seed=seed)(iter(items))
        if shares is not None:
            items = _exactly(items, shares[reader], lambda: self._read(urls, stride, offset))
        for url, key, meta, members, views in items:
            if to_skip > 0:
                to_skip -= 1
                continue
            try:
                yield decode_sample(members, views, self.size, self.with_plucker, meta)
            except Exception as exc:  # noqa: BLE001 - a member that will not decode
                self._bad(f"{url}: sample {key}: {type(exc).__name__}: {exc}", exc)

    def _read(self, urls: list[str], stride: int, offset: int):
        """(url, key, meta, members of the chosen views, views) of every sample this
        reader keeps, in shard order; nothing decoded."""
        n, chosen, url = 0, {}, ""

        def want(key: str, meta: dict):
            nonlocal n
            if self.keys is not None and key not in self.keys:
                return False
            n += 1
            if (n - 1) % stride != offset:
                return False
            try:
                problems = meta_problems(meta)
                if problems:
                    raise DataError("; ".join(problems))
                views = choose_views([v["q"] for v in meta["views"]], self.inputs,
                                     self.targets, view_rng(self.seed, self.epoch, key),
                                     pretrain=self.mode == "pretrain")
            except DataError as exc:
                self._bad(f"{url}: sample {key}: {exc}", exc)
                return False
            chosen[key] = views
            return view_members(views)

        for url in urls:
            try:
                for key, meta, members in iter_shard(
                        url, want, lambda message: self._bad(message, ShardError(message))):
                    yield url, key, meta, members, chosen.pop(key)
            except (ShardError, OSError) as exc:    # empty, cut short, unreadable
                self._bad(str(exc) if isinstance(exc, ShardError) else f"{url}: {exc}", exc)

    def _bad(self, message: str, exc: Exception) -> None:
        """Raise a DataError with `message`, or count and log the skip (`on_error`)."""
        if self.on_error == "raise":
            raise DataError(message) from exc
        self.skipped += 1
        log.warning("skipped %s", message)


def _exactly(items, count: int, again):
    """The first `count` of `items`; when there are fewer, made up by `again()`, a
    fresh reading of the same samples, from its start (the ranks' equal share, see
    `artgen.shards.balance`; nothing is held in memory for it)."""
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
