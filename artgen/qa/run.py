"""Run the checks over a build (every sample or a seeded subset) and write the report.

``qa/report.json`` holds, per sample and per check, the value, the tolerance and
whether it passed, plus a summary per check and the failing samples first.
"""
from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from artgen.qa.checks import check_sample
from artgen.shards.tar import read_tar


def _index(folder: Path) -> list[dict]:
    path = folder / "index.jsonl"
    if not path.exists():
        raise FileNotFoundError(f"{folder}: no index.jsonl (not a build folder?)")
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def run_qa(folder: str | Path, sample: int | None = None, seed: int = 0,
           progress: bool = False) -> dict:
    """Check the samples of a build; writes ``qa/report.json`` and returns it."""
    from tqdm import tqdm
    folder = Path(folder)
    entries = _index(folder)
    if sample is not None and sample < len(entries):
        pick = np.random.default_rng(seed).choice(len(entries), sample, replace=False)
        entries = [entries[i] for i in sorted(pick)]
    by_shard: dict[str, list[str]] = {}
    for e in entries:
        by_shard.setdefault(e["shard"], []).append(e["key"])
    per_sample: dict[str, list[dict]] = {}
    bar = tqdm(total=len(entries), unit="sample", desc="qa", disable=not progress)
    for shard, keys in sorted(by_shard.items()):
        try:
            samples = read_tar(folder / shard)
        except Exception as exc:                     # the whole shard is unreadable
            for key in keys:
                per_sample[key] = [{"check": "members", "value": 1, "tolerance": 0,
                                    "passed": False, "detail": f"{shard}: {exc}"}]
            bar.update(len(keys))
            continue
        for key in keys:
            if key not in samples:
                per_sample[key] = [{"check": "members", "value": 1, "tolerance": 0,
                                    "passed": False, "detail": f"{shard}: sample missing"}]
            else:
                per_sample[key] = [r.record() for r in check_sample(key, samples[key])]
            bar.update(1)
    bar.close()
    summary: dict[str, dict] = {}
    for results in per_sample.values():
        for r in results:
            s = summary.setdefault(r["check"], {"passed": 0, "failed": 0, "worst": 0.0,
                                                "tolerance": r["tolerance"]})
            s["passed" if r["passed"] else "failed"] += 1
            s["worst"] = max(s["worst"], float(r["value"]))
    failing = sorted(k for k, rs in per_sample.items() if not all(r["passed"] for r in rs))
    report = {"folder": str(folder), "samples_checked": len(per_sample),
              "failing_samples": failing, "summary": summary,
              "samples": {k: per_sample[k] for k in failing + sorted(set(per_sample) -
                                                                      set(failing))}}
    out = folder / "qa"
    out.mkdir(exist_ok=True)
    tmp = out / ".report.json.tmp"
    tmp.write_text(json.dumps(report, indent=1))
    os.replace(tmp, out / "report.json")
    return report
