"""The tables of docs/reproduction.md, made from the committed results of
benchmarks/larm_evidence.py (docs/results/larm_evidence/*.json).

    .venv/bin/python benchmarks/evidence_tables.py            # rewrite the tables
    .venv/bin/python benchmarks/evidence_tables.py --check    # exit 1 if one is stale

Each table sits between ``<!-- evidence:NAME -->`` and ``<!-- /evidence:NAME -->``. Over
seeds every figure is the mean ± the standard error over seeds (the seed is the unit);
a difference is taken seed by seed, and "yes" under "2 SE" means it is more than two
standard errors from zero.
"""
from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from artgen.scoring.seeds import over_seeds, paired_by_seed  # noqa: E402

RESULTS = ROOT / "docs" / "results" / "larm_evidence"
DOC = ROOT / "docs" / "reproduction.md"
ARM_ORDER = ("ablation", "token", "token_x64", "pixel")
MEASURES = ("psnr", "fg_psnr", "part_psnr", "ssim", "fg_ssim", "depth_err", "fg_iou",
            "part_iou")
PAIRS = (("token", "ablation"), ("token_x64", "ablation"), ("pixel", "ablation"),
         ("token_x64", "token"), ("pixel", "token"), ("pixel", "token_x64"))
TABLES = ("runs", "counterfactual", "heldout_intermediate", "heldout_input_state",
          "differences", "end_to_end")
NONE_YET = ("_No committed results yet: run `.venv/bin/python benchmarks/larm_evidence.py`, "
            "commit docs/results/larm_evidence/, then this script._")


def load(results: Path) -> tuple[dict[str, dict[int, dict]], dict | None, dict | None]:
    """(arm -> seed -> run record, the baselines record, the end-to-end record)."""
    runs: dict[str, dict[int, dict]] = {}
    for path in sorted(results.glob("*_seed*.json")):
        record = json.loads(path.read_text())
        runs.setdefault(record["arm"], {})[record["seed"]] = record
    extra = [json.loads(p.read_text()) if p.is_file() else None
             for p in (results / "baselines.json", results / "end_to_end.json")]
    order = sorted(runs, key=lambda a: (ARM_ORDER.index(a) if a in ARM_ORDER else 99, a))
    return {a: runs[a] for a in order}, *extra


def _row(cells) -> str:
    return "| " + " | ".join(str(c) for c in cells) + " |"


def _head(names) -> list[str]:
    return [_row(names), _row(["---"] * len(names))]


def runs_table(runs) -> list[str]:
    lines = _head(["arm", "seeds", "steps", "training min per run", "commit"])
    for arm, by_seed in runs.items():
        minutes = over_seeds([r["train_seconds"] / 60 for r in by_seed.values()
                              if r["train_seconds"] is not None])
        steps = sorted({r["steps"] for r in by_seed.values()})
        commits = sorted({r["commit"] for r in by_seed.values()})
        lines.append(_row([arm, ", ".join(map(str, sorted(by_seed))),
                           ", ".join(map(str, steps)), minutes.text(1, sign=False),
                           ", ".join(commits)]))
    return lines


def counterfactual_table(runs) -> list[str]:
    lines = _head(["arm", "part IoU at true q", "at wrong q", "drop", "2 SE",
                   "part PSNR drop (dB)", "2 SE", "q error", "chance", "gain", "2 SE"])
    for arm, by_seed in runs.items():
        cf = [r["counterfactual"] for r in by_seed.values()]

        def pooled(name):
            return over_seeds([c[name] for c in cf])
        drop, pdrop, gain = pooled("part_iou_drop"), pooled("part_psnr_drop"), pooled("q_gain")
        lines.append(_row([arm, pooled("part_iou_true").text(sign=False),
                           pooled("part_iou_wrong").text(sign=False), drop.text(),
                           "yes" if drop.holds else "no", pdrop.text(2),
                           "yes" if pdrop.holds else "no",
                           pooled("q_error").text(sign=False),
                           pooled("q_chance").text(sign=False), gain.text(),
                           "yes" if gain.holds else "no"]))
    return lines


def heldout_table(runs, baselines, group: str) -> list[str]:
    lines = _head(["source", *MEASURES])
    for arm, by_seed in runs.items():
        lines.append(_row([f"{arm} ({len(by_seed)} seeds)", *(
            over_seeds([r["test"][group][m] for r in by_seed.values()]).text(3, sign=False)
            for m in MEASURES)]))
    for name, groups in (baselines or {}).get("test", {}).items():
        row = groups[group]
        lines.append(_row([name, *("-" if row.get(m) is None else f"{row[m]:.3f}"
                                   for m in MEASURES)]))
    return lines


def differences_table(runs) -> list[str]:
    shown = ("psnr", "part_psnr", "part_iou", "depth_err")
    lines = _head(["difference (intermediate q)", *(x for m in shown for x in (m, "2 SE"))])
    for a, b in PAIRS:
        if a not in runs or b not in runs:
            continue
        cells = [f"{a} - {b}"]
        for m in shown:
            d = paired_by_seed({s: r["test"]["intermediate"][m] for s, r in runs[a].items()},
                               {s: r["test"]["intermediate"][m] for s, r in runs[b].items()})
            cells += [d.text(), "yes" if d.holds else "no"]
        lines.append(_row(cells))
    return lines


def end_to_end_table(end_to_end) -> list[str]:
    shown = ("type_accuracy", "axis_angle", "axis_origin", "motion_range", "chamfer_part")
    rates = sorted({k for row in end_to_end["rows"].values()
                    for k in row["table"].get("success_rate", {})})
    lines = _head(["views from", *shown, *(f"success: {k}" for k in rates)])
    for label, row in end_to_end["rows"].items():
        average, success = row["table"].get("average", {}), row["table"].get("success_rate", {})
        lines.append(_row([label, *(f"{average[k]:.3f}" if k in average else "-" for k in shown),
                           *(f"{success[k]:.0%}" if k in success else "-" for k in rates)]))
    return lines


def tables(results: Path = RESULTS) -> dict[str, str]:
    """Every table's markdown, by name."""
    runs, baselines, end_to_end = load(results)
    if not runs:
        return {name: NONE_YET for name in TABLES}
    out = {"runs": runs_table(runs), "counterfactual": counterfactual_table(runs),
           "heldout_intermediate": heldout_table(runs, baselines, "intermediate"),
           "heldout_input_state": heldout_table(runs, baselines, "input_state"),
           "differences": differences_table(runs),
           "end_to_end": end_to_end_table(end_to_end) if end_to_end else [NONE_YET]}
    return {name: "\n".join(lines) for name, lines in out.items()}


def block(name: str, kind: str = "evidence") -> re.Pattern:
    return re.compile(rf"<!-- {kind}:{name} -->\n(.*?)\n?<!-- /{kind}:{name} -->", re.S)


def fill(text: str, made: dict[str, str], kind: str = "evidence") -> str:
    """`text` with every `kind` table block replaced by its made table."""
    for name, table in made.items():
        text = block(name, kind).sub(lambda m: f"<!-- {kind}:{name} -->\n{table}\n"
                                     f"<!-- /{kind}:{name} -->", text)
    return text


def stale(text: str, made: dict[str, str], kind: str = "evidence") -> list[str]:
    """The names of the tables whose block in `text` is missing or differs."""
    found = {name: block(name, kind).search(text) for name in made}
    return [name for name, m in found.items() if m is None or m.group(1) != made[name]]


def cli(description: str, make, results: Path, doc: Path, kind: str, script: str) -> int:
    """Rewrite (or with --check, check) the `kind` tables of `doc` that `make(results)`
    makes; a script's main."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("--check", action="store_true")
    parser.add_argument("--results", type=Path, default=results)
    parser.add_argument("--doc", type=Path, default=doc)
    args = parser.parse_args()
    made, text = make(args.results), args.doc.read_text()
    if args.check:
        bad = stale(text, made, kind)
        if bad:
            print(f"{args.doc}: tables not made from {args.results}: {', '.join(bad)} "
                  f"(run benchmarks/{script})")
            return 1
        print(f"{args.doc}: {len(made)} tables agree with {args.results}")
        return 0
    args.doc.write_text(fill(text, made, kind))
    print(f"{args.doc}: {len(made)} tables written")
    return 0


if __name__ == "__main__":
    sys.exit(cli(__doc__.splitlines()[0], tables, RESULTS, DOC, "evidence",
                 "evidence_tables.py"))
