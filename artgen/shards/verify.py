"""Checks of a finished build against its index (`artgen shards verify`)."""
from __future__ import annotations

import tarfile
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

from artgen.contract import META, SUPPORTED_VERSIONS, VIEW_KINDS, member, meta_problems
from artgen.errors import DataError
from artgen.files import parse_json
from artgen.shards.folder import open_build
from artgen.shards.records import IndexEntry
from artgen.shards.tar import ShardError, sample_sha256


@dataclass
class Report:
    shards: int = 0
    samples: int = 0
    problems: list[str] = field(default_factory=list)
    bytes_read: int = 0            # from a build at a URL: what was downloaded

    @property
    def ok(self) -> bool:
        return not self.problems


def verify(folder: str | Path) -> Report:
    """Every shard readable, every indexed sample present once with its checksum, all
    its members and the current schema; nothing in the shards that the index lacks; a
    manifest that says the build is complete. `folder` may be a storage URL: every
    shard is then streamed from it (`bytes_read`)."""
    build = open_build(folder)
    report = Report()
    if not build.is_build():
        report.problems.append(f"{build.where}: no {build.INDEX} (not a build folder?)")
        return report
    index = build.index()
    by_shard: dict[str, list[IndexEntry]] = {}
    for entry in index:
        by_shard.setdefault(entry.shard, []).append(entry)
    keys = Counter(e.key for e in index)
    report.problems += [f"index.jsonl: key {k} listed {n} times" for k, n in keys.items()
                        if n > 1]
    on_disk = build.shard_files()
    report.problems += [f"{name}: a shard the index does not list" for name in sorted(on_disk)
                        if name not in by_shard]
    for shard, entries in sorted(by_shard.items()):
        report.shards += 1
        path = build.shard_path(shard)
        if shard not in on_disk:
            report.problems.append(f"{shard}: listed in the index but missing")
            continue
        try:
            samples = build.read_shard(shard)
        except ShardError as exc:
            report.problems.append(str(exc).replace(f"{path}: ", f"{shard}: "))
            continue
        except (tarfile.TarError, EOFError, OSError) as exc:
            report.problems.append(f"{shard}: unreadable ({exc}); truncated or corrupt")
            continue
        for key in set(samples) - {e.key for e in entries}:
            report.problems.append(f"{shard}: sample {key} is not in the index")
        for e in entries:
            members = samples.get(e.key)
            if members is None:
                report.problems.append(f"{shard}: sample {e.key} missing")
                continue
            report.samples += 1
            report.problems += _check_sample(shard, e, members)
    if not build.manifest_path.is_file():
        report.problems.append(f"{build.MANIFEST}: missing: the build stopped before its "
                               f"first shard was recorded ({len(index)} samples indexed, "
                               "the number planned unknown): run it again")
    else:
        manifest = build.manifest()
        if not manifest.complete:
            report.problems.append(
                f"{build.MANIFEST}: the build is not complete: {len(index)} samples "
                f"indexed, {manifest.planned} planned ({manifest.failures} failed, "
                f"{manifest.missing} neither built nor recorded as failed): run it again")
    report.bytes_read = build.bytes_read
    return report


def _check_sample(shard: str, entry: IndexEntry, members: dict[str, bytes]) -> list[str]:
    where = f"{shard}: {entry.key}"
    if META not in members:
        return [f"{where}: no {META}"]
    problems = []
    if sample_sha256(members) != entry.sha256:
        problems.append(f"{where}: checksum differs from the index")
    try:
        meta = parse_json(members[META], f"{where}: {META}")
    except DataError as exc:
        return problems + [str(exc)]
    bad = meta_problems(meta)
    if bad:
        return problems + [f"{where}: {p}" for p in bad]
    if meta.get("schema_version") not in SUPPORTED_VERSIONS:
        problems.append(f"{where}: schema_version {meta.get('schema_version')} "
                        f"(this artgen reads {', '.join(map(str, SUPPORTED_VERSIONS))})")
    for i in range(len(meta.get("views", []))):
        missing = [member(i, k) for k in VIEW_KINDS if member(i, k) not in members]
        if missing:
            problems.append(f"{where}: view {i} lacks {', '.join(missing)}")
    return problems
