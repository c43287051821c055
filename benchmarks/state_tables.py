"""The state-learned tables of docs/reproduction.md (issue 48), made from the committed
results of benchmarks/larm_state.py (docs/results/larm_state/<protocol>/*.json).

    .venv/bin/python benchmarks/state_tables.py            # rewrite the tables
    .venv/bin/python benchmarks/state_tables.py --check    # exit 1 if one is stale

Each table sits between ``<!-- state:NAME -->`` and ``<!-- /state:NAME -->``. Every
figure is the mean ± the standard error over seeds (the seed is the unit); a
difference is taken seed by seed; "yes" under "2 SE" means more than two standard
errors from zero. Scores are on the test split; "q error" is the counterfactual test's
(the grid q whose prediction matches the target best, against the true q), "chance"
the error of always answering the grid's middle.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))
from evidence_tables import _head, _row, cli, stale  # noqa: E402, F401

from artgen.scoring.seeds import over_seeds, paired_by_seed  # noqa: E402

RESULTS = ROOT / "docs" / "results" / "larm_state"
DOC = ROOT / "docs" / "reproduction.md"
KIND = "state"
ARMS = ("ablation", "token", "official")
PROTOCOLS = ("seen", "curve")
PAIRS = (("token", "ablation"), ("official", "ablation"), ("official", "token"))
NONE_YET = ("_No committed results yet: run `.venv/bin/python benchmarks/larm_state.py`, "
            "commit docs/results/larm_state/, then benchmarks/state_tables.py._")


def load(results: Path, protocol: str) -> tuple[dict, dict | None]:
    """((steps, arm) -> seed -> run record, the baselines record) of a protocol."""
    runs: dict = {}
    for path in sorted((results / protocol).glob("*_seed*.json")):
        r = json.loads(path.read_text())
        runs.setdefault((r["steps"], r["arm"]), {})[r["seed"]] = r
    order = sorted(runs, key=lambda k: (k[0], ARMS.index(k[1]) if k[1] in ARMS else 9))
    base = results / protocol / "baselines.json"
    return {k: runs[k] for k in order}, json.loads(base.read_text()) if base.is_file() else None


def _yes(value) -> str:
    return "yes" if value.holds else "no"


def scores_table(runs: dict, baselines: dict | None) -> list[str]:
    lines = _head(["steps", "arm", "seeds", "part IoU, intermediate q", "PSNR, intermediate q",
                   "q error", "chance", "q gain", "2 SE", "part IoU drop at a wrong q",
                   "2 SE"])
    for (steps, arm), by_seed in runs.items():
        rs = list(by_seed.values())

        def test(m):
            return over_seeds([r["test"]["intermediate"][m] for r in rs])

        def cf(m):
            return over_seeds([r["counterfactual"][m] for r in rs])
        gain, drop = cf("q_gain"), cf("part_iou_drop")
        lines.append(_row([steps, arm, len(rs), test("part_iou").text(sign=False),
                           test("psnr").text(2, sign=False), cf("q_error").text(sign=False),
                           cf("q_chance").text(sign=False), gain.text(), _yes(gain),
                           drop.text(), _yes(drop)]))
    for name, groups in (baselines or {}).get("test", {}).items():
        row = groups["intermediate"]
        lines.append(_row(["-", name, "-", f"{row['part_iou']:.3f}", f"{row['psnr']:.2f}",
                           "-", "-", "-", "-", "-", "-"]))
    return lines


def differences_table(runs: dict) -> list[str]:
    measures = (("part_iou", "part IoU"), ("psnr", "PSNR"), ("q_gain", "q gain"))
    lines = _head(["steps", "difference", *(x for _, m in measures for x in (m, "2 SE"))])
    for steps in sorted({s for s, _ in runs}):
        for a, b in PAIRS:
            if (steps, a) not in runs or (steps, b) not in runs:
                continue
            cells = [steps, f"{a} - {b}"]
            for key, _ in measures:
                def value(r):
                    return r["counterfactual"][key] if key == "q_gain" else \
                        r["test"]["intermediate"][key]
                d = paired_by_seed({s: value(r) for s, r in runs[steps, a].items()},
                                   {s: value(r) for s, r in runs[steps, b].items()})
                cells += [d.text(2 if key == "psnr" else 3), _yes(d)]
            lines.append(_row(cells))
    return lines


def runs_table(results: Path) -> list[str]:
    lines = _head(["protocol", "steps", "arm", "seeds", "training min per run", "commit"])
    for protocol in PROTOCOLS:
        for (steps, arm), by_seed in load(results, protocol)[0].items():
            minutes = over_seeds([r["train_seconds"] / 60 for r in by_seed.values()
                                  if r["train_seconds"] is not None])
            lines.append(_row([protocol, steps, arm, ", ".join(map(str, sorted(by_seed))),
                               minutes.text(1, sign=False),
                               ", ".join(sorted({r["commit"] for r in by_seed.values()}))]))
    return lines


def tables(results: Path = RESULTS) -> dict[str, str]:
    """Every table's markdown, by name."""
    out = {"runs": runs_table(results)}
    for protocol in PROTOCOLS:
        runs, baselines = load(results, protocol)
        out[protocol] = scores_table(runs, baselines) if runs else [NONE_YET]
        out[f"{protocol}_differences"] = differences_table(runs) if runs else [NONE_YET]
    return {name: "\n".join(lines) for name, lines in out.items()}


if __name__ == "__main__":
    sys.exit(cli(__doc__.splitlines()[0], tables, RESULTS, DOC, KIND, "state_tables.py"))
