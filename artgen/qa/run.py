"""Run the checks over a build (every sample or a seeded subset) and write the report.

``qa/report.json`` holds, per sample and per check, the value, the tolerance and
whether it passed, plus a summary per check and the failing samples first.
"""
from __future__ import annotations

from collections import Counter
from pathlib import Path

import numpy as np

from artgen.shards.folder import open_build
from artgen.files import write_json
from artgen.qa.checks import CHECKS, decode


def _sample_stats(stats: dict, sample) -> None:
    meta = sample.meta
    stats["q"] += [v["q"] for v in meta["views"]]
    for fg, part in zip(sample.fg, sample.part):
        stats["fg_share"].append(float(np.mean(fg > 0)))
        stats["part_share"].append(float(np.mean(part > 0)))
    stats["categories"][meta["object"]["category"] or "?"] += 1
    joint = meta["target_joint"]
    stats["joint_types"][joint["type"] if joint else "static"] += 1


def run_qa(folder: str | Path, sample: int | None = None, seed: int = 0,
           progress: bool = False, pictures: int = 24) -> dict:
    """Check the samples of a build; writes ``qa/report.json``, ``qa/index.html`` with
    a sheet per failing sample (and up to `pictures` passing ones) and plots."""
    from tqdm import tqdm

    from artgen.qa.report import plots, sample_sheet, write_html
    build = open_build(folder).require()
    folder = build.path
    entries = build.index()
    if sample is not None and sample < len(entries):
        pick = np.random.default_rng(seed).choice(len(entries), sample, replace=False)
        entries = [entries[i] for i in sorted(pick)]
    by_shard: dict[str, list[str]] = {}
    for e in entries:
        by_shard.setdefault(e.shard, []).append(e.key)
    per_sample: dict[str, list[dict]] = {}
    stats = {"q": [], "fg_share": [], "part_share": [], "categories": Counter(),
             "joint_types": Counter()}
    out = build.qa_dir
    (out / "samples").mkdir(parents=True, exist_ok=True)
    sheets: dict[str, str] = {}
    bar = tqdm(total=len(entries), unit="sample", desc="qa", disable=not progress)
    for shard, keys in sorted(by_shard.items()):
        try:
            samples = build.read_shard(shard)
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
                decoded, results = decode(key, samples[key])
                if decoded is not None:
                    for check in CHECKS:
                        results += check(decoded)
                    _sample_stats(stats, decoded)
                per_sample[key] = [r.record() for r in results]
                passed = all(r.passed for r in results)
                if decoded is not None and (not passed or len(sheets) < pictures):
                    name = f"samples/{key}.png"
                    sample_sheet(decoded).save(out / name)
                    sheets[key] = name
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
    build_failures = Counter(f.stage for f in build.failures())
    q_bins = np.histogram(stats["q"], bins=10, range=(0, 1))[0].tolist() if stats["q"] else []
    report = {"folder": build.where, "samples_checked": len(per_sample),
              "failing_samples": failing, "summary": summary,
              "stats": {"views_per_q_bin": q_bins,
                        "categories": dict(stats["categories"]),
                        "joint_types": dict(stats["joint_types"]),
                        "fg_share_mean": float(np.mean(stats["fg_share"] or [0])),
                        "part_share_mean": float(np.mean(stats["part_share"] or [0])),
                        "build_failures": dict(build_failures)},
              "samples": {k: per_sample[k] for k in failing + sorted(set(per_sample) -
                                                                      set(failing))}}
    plot_files = plots(stats, out / "plots") if stats["q"] else []
    write_html(report, plot_files, sheets, out / "index.html")
    write_json(out / "report.json", report)
    return report
