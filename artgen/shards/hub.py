"""Hugging Face `datasets` rows of a build, as the loader's tensors.

``datasets.load_dataset(build_folder)`` reads every split through the build's card
(`artgen.shards.card`); a build at a storage URL, which `datasets` cannot take as a
folder, by webdataset's builder with the card's files and features
(``load_dataset("webdataset", **load_arguments(url))``); a row holds ``meta.json`` (a dict), each view's RGB and masks
(PIL images) and its depth (EXR bytes). :func:`larm_sample` turns a row into exactly
what :class:`~artgen.shards.loader.LarmShards` yields for that sample in that epoch
(the same views chosen from the same seed, the same pixels, depth as float32, masks as
bool; `datasets` stores JSON numbers to 10 decimal places, so cameras agree with the
shards' to 1e-10, their float32 tensors to a unit in the last place), and
:func:`collate` makes a DataLoader's batch of them. :func:`concatenate` joins builds
only when their rows have the same columns, and says which differ when not.
"""
from __future__ import annotations

import json

import numpy as np

from artgen.contract import META, decode, member, meta_problems
from artgen.errors import DataError
from artgen.shards.decode import choose_views, decode_sample, view_rng


def load_arguments(source) -> dict:
    """`datasets.load_dataset("webdataset", **load_arguments(source))` for the build at
    `source` (a folder or a storage URL): ``data_files``, every split's shard URLs from
    the index (heldout included), and ``features``, those its card declares."""
    from datasets import Features, Image, Value
    from datasets.features import Json

    from artgen.shards.card import features
    from artgen.shards.folder import open_build
    build = open_build(source).require()
    manifest = build.manifest()
    files = {split: [str(build.shard_path(s)) for s in build.shards(split)]
             for split in dict.fromkeys(e.split for e in build.index())}
    recipe = json.loads(build.build_path.read_bytes())["recipe"]     # what the card says
    links = recipe["render"]["links"]
    kinds = {"json": Json(), "image": Image(), "binary": Value("binary"),
             "string": Value("string")}
    return {"data_files": files, "features": Features(
        {n: kinds[d] for n, d in features(manifest.views_per_sample, links)})}


def _array(value, kind: str) -> np.ndarray:
    """A row's member as `contract.decode` gives it: PIL image, {"bytes": ...} (an
    Image column read with decode=False) or raw bytes (the depth EXRs)."""
    if isinstance(value, dict):
        value = value["bytes"]
    if isinstance(value, (bytes, bytearray)):
        return decode({member(0, kind): bytes(value)}, 0, kind)
    if kind == "rgb":
        return np.asarray(value.convert("RGB"))
    return np.asarray(value)


def larm_sample(row: dict, inputs: int = 3, targets: int = 1,
                size: int | tuple[int, int] | None = None, seed: int = 0, epoch: int = 0,
                mode: str = "larm", with_plucker: bool = False) -> dict:
    """The loader's sample of one `datasets` row (the arguments as LarmShards'); a row
    whose metadata or members cannot be used is a DataError naming the row and the
    member, as the loader names the shard, the sample and the member."""
    name = f"row {row.get('__key__', '?')}"
    meta = row.get(META)
    if not isinstance(meta, dict):
        raise DataError(f"{name}: {META} is not a decoded record")
    problems = meta_problems(meta)
    if problems:
        raise DataError(f"{name}: {'; '.join(problems)}")
    name = f"row {meta['key']}"
    views = choose_views([v["q"] for v in meta["views"]], inputs, targets,
                         view_rng(seed, epoch, meta["key"]), pretrain=mode == "pretrain")
    size = (size, size) if isinstance(size, int) else size

    def read(i: int, kind: str) -> np.ndarray:
        value = row.get(member(i, kind))
        if value is None:
            raise DataError(f"{name}: no {member(i, kind)}")
        try:
            return _array(value, kind)
        except Exception as exc:  # noqa: BLE001 - PIL and OpenEXR raise many types
            raise DataError(f"{name}: {member(i, kind)} does not decode "
                            f"({type(exc).__name__}: {exc})") from None

    return decode_sample({}, views, size, with_plucker, meta, read)


def collate(inputs: int = 3, targets: int = 1, size=None, seed: int = 0, epoch: int = 0,
            mode: str = "larm"):
    """A DataLoader `collate_fn` for `datasets` rows: each row as :func:`larm_sample`,
    stacked as torch's default collate stacks LarmShards' samples."""
    from torch.utils.data import default_collate

    def collate_rows(rows: list[dict]) -> dict:
        return default_collate([larm_sample(r, inputs, targets, size, seed, epoch, mode)
                                for r in rows])
    return collate_rows


def concatenate(parts: list, names: list[str] | None = None):
    """`datasets.concatenate_datasets` of builds' splits, after checking that their
    columns agree (views per sample, link maps): a DataError naming what differs,
    instead of an error from inside `datasets`."""
    import datasets
    if names is not None and len(names) != len(parts):
        raise DataError(f"concatenate: {len(parts)} parts but {len(names)} names")
    names = names or [f"dataset {k}" for k in range(len(parts))]
    first = parts[0].features
    for name, part in zip(names[1:], parts[1:]):
        if part.features != first:
            ours, theirs = set(first), set(part.features)
            extra = sorted(theirs - ours)[:3] or sorted(ours - theirs)[:3]
            raise DataError(f"{name} does not concatenate with {names[0]}: "
                            f"{_views(part.features)} views against {_views(first)}"
                            + (f" (columns {', '.join(extra)} differ)" if extra else
                               " (the column types differ: rebuild with this artgen)"))
    return datasets.concatenate_datasets(parts)


def _views(features) -> int:
    return sum(1 for name in features if name.endswith(".rgb.png"))


__all__ = ["collate", "concatenate", "larm_sample"]
