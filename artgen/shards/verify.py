"""Checks of a finished build against its index, and a summary of what it holds."""
from __future__ import annotations

import json
import tarfile
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

from artgen.render.viewset import SCHEMA_VERSION, VIEW_FILES
from artgen.shards.tar import read_tar, sample_sha256


def _jsonl(path: Path) -> list[dict]:
    if not path.exists():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


@dataclass
class Report:
    shards: int = 0
    samples: int = 0
    problems: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.problems


def verify(folder: str | Path) -> Report:
    """Every shard readable, every indexed sample present once with its checksum, all
    its members and the current schema; nothing in the shards that the index lacks."""
    folder = Path(folder)
    report = Report()
    if not (folder / "index.jsonl").exists():
        report.problems.append(f"{folder}: no index.jsonl (not a build folder?)")
        return report
    index = _jsonl(folder / "index.jsonl")
    by_shard: dict[str, list[dict]] = {}
    for entry in index:
        by_shard.setdefault(entry["shard"], []).append(entry)
    keys = Counter(e["key"] for e in index)
    report.problems += [f"index.jsonl: key {k} listed {n} times" for k, n in keys.items()
                        if n > 1]
    on_disk = sorted(p.name for p in folder.glob("*.tar"))
    report.problems += [f"{name}: a shard the index does not list" for name in on_disk
                        if name not in by_shard]
    for shard, entries in sorted(by_shard.items()):
        report.shards += 1
        path = folder / shard
        if not path.exists():
            report.problems.append(f"{shard}: listed in the index but missing")
            continue
        try:
            samples = read_tar(path)
        except (tarfile.TarError, EOFError, OSError) as exc:
            report.problems.append(f"{shard}: unreadable ({exc}); truncated or corrupt")
            continue
        for key in set(samples) - {e["key"] for e in entries}:
            report.problems.append(f"{shard}: sample {key} is not in the index")
        for e in entries:
            members = samples.get(e["key"])
            if members is None:
                report.problems.append(f"{shard}: sample {e['key']} missing")
                continue
            report.samples += 1
            report.problems += _check_sample(shard, e, members)
    return report


def _check_sample(shard: str, entry: dict, members: dict[str, bytes]) -> list[str]:
    where = f"{shard}: {entry['key']}"
    if "meta.json" not in members:
        return [f"{where}: no meta.json"]
    problems = []
    if sample_sha256(members) != entry["sha256"]:
        problems.append(f"{where}: checksum differs from the index")
    try:
        meta = json.loads(members["meta.json"])
    except ValueError as exc:
        return problems + [f"{where}: meta.json is not JSON ({exc})"]
    if meta.get("schema_version") != SCHEMA_VERSION:
        problems.append(f"{where}: schema_version {meta.get('schema_version')} "
                        f"(expected {SCHEMA_VERSION})")
    for i in range(len(meta.get("views", []))):
        missing = [m for m in VIEW_FILES if f"{i:03d}.{m}" not in members]
        if missing:
            problems.append(f"{where}: view {i} lacks {', '.join(missing)}")
    return problems


def stats(folder: str | Path) -> dict:
    """What a build holds: samples, objects and categories per split, joint types,
    views, bytes, and failures by stage."""
    folder = Path(folder)
    manifest = json.loads((folder / "manifest.json").read_text())
    index = _jsonl(folder / "index.jsonl")
    failures = _jsonl(folder / "failures.jsonl")
    objects = {o["name"]: o for o in manifest["objects"]}
    per_split: dict[str, dict] = {}
    for e in index:
        s = per_split.setdefault(e["split"], {"samples": 0, "views": 0, "objects": set(),
                                              "categories": Counter()})
        s["samples"] += 1
        s["views"] += e["views"]
        if e["object"] not in s["objects"]:
            s["categories"][objects.get(e["object"], {}).get("category", "?")] += 1
        s["objects"].add(e["object"])
    size = sum(s["bytes"] for s in manifest["shards"].values())
    return {
        "samples": len(index), "views": sum(e["views"] for e in index),
        "shards": len(manifest["shards"]), "bytes": size,
        "bytes_per_sample": size / len(index) if index else 0,
        "splits": {k: {"samples": v["samples"], "views": v["views"],
                       "objects": len(v["objects"]), "categories": dict(v["categories"])}
                   for k, v in sorted(per_split.items())},
        "failures": dict(Counter(f["stage"] for f in failures)),
        "complete": manifest.get("complete", False),
    }
