"""The build folder's dataset card (``README.md``): what Hugging Face `datasets` and the
Hub read before any shard.

Its YAML header names every split's shard files (``configs``), so
``datasets.load_dataset(build_folder)`` finds all three splits (without it `datasets`
guesses splits from file names and drops ``heldout``), and declares the features, the
same for every build of the contract with the same views per sample: ``meta.json`` as
JSON (its nested records differ between static and articulated builds, renderers and
lights, which inferred types cannot reconcile), each view's RGB and masks as images and
its depth EXR as bytes (`artgen.shards.hub` decodes rows to the loader's tensors).
The config's description carries a fingerprint of the samples: `datasets` keys its
cache of a local folder by the card and the shard-name patterns, not by the shards, so
without it a build rebuilt in place (or another of the same folder name) read back the
first build's rows.
The body says what was built, from what, and under which terms. Plain text, written
by hand: no YAML or `datasets` import on the build's path.
"""
from __future__ import annotations

import hashlib
import json
from collections.abc import Iterable

from artgen.contract import META, VIEW_KINDS, member
from artgen.shards.folder import BuildFolder

CARD = BuildFolder.CARD
#: the columns datasets' webdataset builder adds to every row
KEY_COLUMNS = (("__key__", "string"), ("__url__", "string"))
#: the terms of each object source, for the card's licence fields
SOURCE_TERMS = {
    "procedural": ("mit", "artgen's procedural objects and textures (MIT, as artgen)"),
    "partnet": ("other", "PartNet-Mobility (SAPIEN): non-commercial research use under "
                         "the SAPIEN terms of use"),
    "static": ("other", "the static meshes' own licences (not recorded by artgen)"),
    "infinigen": ("bsd-3-clause", "objects made by Infinigen-Sim's generators (Infinigen "
                                  "is BSD-3-Clause; its assets are free to use)"),
}


def features(views: int, links: bool = False) -> list[tuple[str, str]]:
    """(column, dtype) of a build's rows, in the YAML's `dtype` names."""
    kinds = (*VIEW_KINDS, "links") if links else VIEW_KINDS
    cols = [*KEY_COLUMNS, (META, "json")]
    for i in range(views):
        cols += [(member(i, k), "binary" if k == "depth" else "image") for k in kinds]
    return cols


def fingerprint(samples: Iterable[tuple[str, str]]) -> str:
    """16 hex digits of sha256 over the (key, sample sha256) pairs, in key order."""
    lines = "".join(f"{key} {sha}\n" for key, sha in sorted(samples))
    return hashlib.sha256(lines.encode()).hexdigest()[:16]


def _quoted(text: str) -> str:
    return json.dumps(str(text))        # a JSON string is a valid YAML scalar


def card_text(*, recipe: str, source: str, views: int, links: bool, splits: dict[str, int],
              categories: dict[str, int], objects: int, artgen_version: str,
              schema_version: int, samples_fingerprint: str,
              split_bytes: dict[str, int] | None = None) -> str:
    """The whole README.md: `splits` maps split -> samples (splits without samples are
    left out of the configs), `split_bytes` split -> bytes of its shards (datasets 5
    reads a split's record only with its num_bytes), `categories` category -> objects,
    `samples_fingerprint` from `fingerprint`."""
    licence, terms = SOURCE_TERMS.get(source, ("other", f"the terms of source '{source}'"))
    present = [s for s, n in splits.items() if n]
    lines = ["---", f"license: {licence}"]
    if licence == "other":
        lines += [f"license_name: {source}-terms"]
    lines += [f"pretty_name: {_quoted(f'artgen build {recipe}')}",
              "tags:", "- articulated-objects", "- novel-view-synthesis", "- webdataset"]
    if present:                  # no samples: no config (datasets then says it is empty)
        lines += ["configs:", "- config_name: default",
                  f"  description: {_quoted(f'artgen samples {samples_fingerprint}')}",
                  "  data_files:"]
    for split in present:
        lines += [f"  - split: {split}", f"    path: {_quoted(f'{split}-*.tar')}"]
    lines += ["dataset_info:", "  features:"]
    for name, dtype in features(views, links):
        lines += [f"  - name: {_quoted(name)}", f"    dtype: {dtype}"]
    lines += ["  splits:"] if present else []
    for split in present:
        lines += [f"  - name: {split}", f"    num_bytes: {(split_bytes or {}).get(split, 0)}",
                  f"    num_examples: {splits[split]}"]
    lines += ["---", "", f"# artgen build `{recipe}`", "",
              f"Rendered with artgen {artgen_version} (sample schema {schema_version}): "
              f"{sum(splits.values())} samples of {objects} objects, {views} views each "
              "(RGB, planar depth, foreground and movable-part masks, cameras and joint "
              "states in `meta.json`). Splits are by object.", "",
              "| split | samples |", "|---|---|"]
    lines += [f"| {s} | {splits[s]} |" for s in splits]
    lines += ["", "| category | objects |", "|---|---|"]
    lines += [f"| {c or '?'} | {n} |" for c, n in sorted(categories.items())]
    lines += ["", f"Objects: {terms}. The renders inherit those terms.", "",
              "Load it with `datasets.load_dataset(FOLDER)` (every split), decode a row to "
              "the training tensors with `artgen.shards.hub.larm_sample`, or stream the "
              "shards with `artgen.shards.loader.LarmShards` or `webdataset`.", ""]
    return seal("\n".join(lines))


SEAL = "<!-- artgen dataset card, sha256 {} -->"


def seal(text: str) -> str:
    """`text` with a last line holding its own digest, so a rerun can tell the card it
    wrote from one a user has edited since (which it then leaves alone)."""
    digest = hashlib.sha256(text.encode()).hexdigest()[:16]
    return f"{text}\n{SEAL.format(digest)}\n"


def is_own_card(text: str) -> bool:
    """Whether `text` is a card artgen wrote, unedited (see :func:`seal`)."""
    return seal(text.rstrip("\n").rpartition("\n")[0]) == text
