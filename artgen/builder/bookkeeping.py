"""A build's own files beside its shards: the recipe's stamp (``build.json``, which a
rerun must match), the manifest made from the index and failure records, and the
dataset card made from the manifest (`artgen.shards.card`)."""
from __future__ import annotations

import json
import logging
from collections import Counter

from artgen import __version__
from artgen.builder.jobs import BuildPlan
from artgen.builder.recipe import Recipe
from artgen.contract import SCHEMA_VERSION
from artgen.errors import BuildError, DataError
from artgen.files import parse_json, write_bytes, write_json
from artgen.shards.card import CARD, card_text, fingerprint, is_own_card
from artgen.shards.records import SPLITS, FailureRecord, IndexEntry, Manifest
from artgen.shards.staging import Staging

log = logging.getLogger(__name__)

#: settings that say where inputs are, not what they are: a resumed build may read the
#: same objects from another path (a relative one, another node's mount point)
LOCATIONS = {"objects.data_root"}


def recipe_changes(old: dict, new: dict, defaults: dict, where: str = "") -> list[str]:
    """The settings in which two recorded recipes differ (LOCATIONS aside). A setting
    the old record lacks was made by an artgen that did not have it, so it behaved as
    the default: it counts as changed only when the new value is not the default."""
    out = []
    for key in sorted(set(old) | set(new)):
        name = f"{where}{key}"
        if name in LOCATIONS:
            continue
        if key not in new:
            out.append(f"{name} is no longer a setting")
        elif key not in old:
            if new[key] != (defaults or {}).get(key):
                out.append(f"{name} = {new[key]!r} is new")
        elif isinstance(old[key], dict) and isinstance(new[key], dict):
            out += recipe_changes(old[key], new[key], (defaults or {}).get(key) or {},
                                  name + ".")
        elif old[key] != new[key]:
            out.append(f"{name}: {old[key]!r} in the folder, {new[key]!r} now")
    return out


def claim(folder: Staging, recipe: Recipe, where: str) -> bool:
    """Stamp the folder with the recipe (or check a rerun's recipe against it); whether
    the dataset card is artgen's to write: not over a user's README.md."""
    stamp = folder.build_path
    card = not (folder.path / CARD).exists()
    record = json.loads(json.dumps({"recipe": recipe.record(), "artgen": __version__,
                                    "card": card}))
    if stamp.exists():
        old = parse_json(stamp.read_bytes(), str(stamp))
        if not isinstance(old, dict) or not isinstance(old.get("recipe"), dict):
            raise DataError(f"{stamp}: not an artgen build record (no recipe)")
        defaults = json.loads(json.dumps(Recipe().record()))
        changed = recipe_changes(old["recipe"], record["recipe"], defaults)
        if changed:
            raise BuildError(f"{where} holds a build of another recipe "
                             f"({changed[0]}; see {stamp}); use a new folder")
        return old.get("card", True)
    write_json(stamp, record)
    if not card:
        log.warning("%s holds a README.md of its own: no dataset card is written "
                    "(datasets then guesses the splits from file names)", folder.path)
    return card


def manifest_of(recipe: Recipe, plan: BuildPlan, index: dict[str, IndexEntry],
                failures: dict[str, FailureRecord], sizes: dict[str, int]
                ) -> tuple[Manifest, set[str]]:
    """The manifest of what the records say, with the shards' `sizes`; and the keys
    indexed whose shard is gone (not counted as built)."""
    shards: dict[str, dict] = {}
    for e in index.values():
        s = shards.setdefault(e.shard, {"split": e.split, "samples": 0})
        s["samples"] += 1
    lost = set()
    for name, s in shards.items():
        s["bytes"] = sizes.get(name, 0)
        if name not in sizes:
            lost |= {k for k, e in index.items() if e.shard == name}
    missing = len({j.key for j in plan.jobs} - (set(index) - lost) - set(failures))
    splits = {split: {"samples": sum(1 for e in index.values() if e.split == split),
                      "objects": sorted({o.name for o in plan.objects
                                         if o.split == split and not o.error})}
              for split in SPLITS}
    return Manifest(
        schema_version=SCHEMA_VERSION, artgen=__version__, recipe=recipe.name,
        seed=recipe.seed, views_per_sample=recipe.plan.total_views,
        samples=len(index), failures=len(failures), planned=len(plan.jobs),
        missing=missing, complete=missing == 0, splits=splits,
        shards=dict(sorted(shards.items())),
        objects=[{"name": o.name, "category": o.category, "split": o.split,
                  "joints": o.joints, "error": o.error} for o in plan.objects]), lost


def write_card(folder: Staging, recipe: Recipe, manifest: Manifest,
               index: dict[str, IndexEntry], lost: set[str]) -> None:
    """The dataset card of `manifest`, unless the card there was edited by a person."""
    written = folder.path / CARD
    if written.is_file() and not is_own_card(written.read_text(errors="replace")):
        log.warning("%s was edited since artgen wrote it: left as it is (its splits "
                    "and counts are not updated; delete it to have it written again)",
                    written)
        return
    usable = [o for o in manifest.objects if not o["error"]]
    write_bytes(written, card_text(
        recipe=recipe.name, source=recipe.objects.source,
        views=recipe.plan.total_views, links=recipe.render.links,
        splits={s: v["samples"] for s, v in manifest.splits.items()},
        categories=dict(Counter(o["category"] for o in usable)), objects=len(usable),
        artgen_version=__version__, schema_version=SCHEMA_VERSION,
        samples_fingerprint=fingerprint((k, e.sha256) for k, e in index.items()
                                        if k not in lost),
        split_bytes={split: sum(s["bytes"] for s in manifest.shards.values()
                                if s["split"] == split) for split in SPLITS}).encode())
