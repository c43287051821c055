"""The tables of the reproduction and of the benchmarks are made from the committed
results, and made right: means and standard errors over seeds, differences seed by
seed, claims at 2 SE."""
import json
import math
import sys

import pytest

from artgen.scoring.seeds import over_seeds, paired_by_seed
from conftest import REPO

sys.path.insert(0, str(REPO / "benchmarks"))
import evidence_tables  # noqa: E402


def test_the_committed_tables_are_made_from_the_committed_results():
    made = evidence_tables.tables()
    assert evidence_tables.stale(evidence_tables.DOC.read_text(), made) == [], \
        "docs/reproduction.md is stale: run benchmarks/evidence_tables.py"


def test_over_seeds_and_paired_differences():
    s = over_seeds([1.0, 2.0, 3.0])
    assert (s.mean, s.n) == (2.0, 3) and s.se == pytest.approx(1 / math.sqrt(3))
    assert s.holds and not over_seeds([0.1, -0.1, 0.3]).holds
    assert math.isnan(over_seeds([5.0]).se) and not over_seeds([5.0]).holds
    assert over_seeds([math.nan, None, 1.0]).n == 1
    # by seed: the shared seeds only; a constant difference has no spread and holds
    d = paired_by_seed({0: 1.0, 1: 2.0, 2: 3.0}, {0: 0.5, 1: 1.5, 2: 2.5, 3: 9.0})
    assert (d.mean, d.se, d.n) == (0.5, 0.0, 3) and d.holds
    assert s.text() == "+2.000 ± 0.577" and over_seeds([]).text() == "-"


def _run(arm, seed, part_iou, drop, gain):
    groups = {g: {m: part_iou for m in evidence_tables.MEASURES}
              for g in ("input_state", "intermediate")}
    cf = {"targets": 10, "part_iou_true": part_iou, "part_iou_wrong": part_iou - drop,
          "part_iou_drop": drop, "part_psnr_true": 20.0, "part_psnr_wrong": 20.0 - drop,
          "part_psnr_drop": drop, "q_error": 0.3 - gain, "q_chance": 0.3, "q_gain": gain}
    return {"arm": arm, "seed": seed, "steps": 100, "commit": "abc", "train_seconds": 60.0,
            "test": groups, "counterfactual": cf}


def test_tables_from_results_pool_over_seeds_and_mark_what_holds(tmp_path):
    for seed, (iou, drop) in enumerate([(0.30, 0.10), (0.32, 0.12), (0.34, 0.14)]):
        (tmp_path / f"pixel_seed{seed}.json").write_text(json.dumps(
            _run("pixel", seed, iou, drop, 0.1)))
        (tmp_path / f"ablation_seed{seed}.json").write_text(json.dumps(
            _run("ablation", seed, 0.30 + [0.02, -0.01, 0.0][seed], 0.0, 0.0)))
    (tmp_path / "baselines.json").write_text(json.dumps({"test": {"nearest input": {
        g: {m: 0.25 for m in evidence_tables.MEASURES}
        for g in ("input_state", "intermediate")}}}))
    made = evidence_tables.tables(tmp_path)
    # arms in their fixed order, the ablation first; levels unsigned, over 3 seeds
    cf = made["counterfactual"].splitlines()
    assert cf[2].startswith("| ablation |") and cf[3].startswith("| pixel |")
    cells = [c.strip() for c in cf[3].split("|")[1:-1]]
    assert cells[1] == "0.320 ± 0.012" and cells[3] == "+0.120 ± 0.012" and cells[4] == "yes"
    assert [c.strip() for c in cf[2].split("|")[1:-1]][4] == "no"       # drop 0 ± 0
    # pixel - ablation on part IoU, seed by seed: -0.02, 0.03, 0.04 -> +0.017 ± 0.019
    row = next(r for r in made["differences"].splitlines() if r.startswith("| pixel - abl"))
    cells = [c.strip() for c in row.split("|")[1:-1]]
    assert cells[5] == "+0.017 ± 0.019" and cells[6] == "no"
    assert "| nearest input | 0.250 |" in made["heldout_intermediate"]
    assert made["end_to_end"] == evidence_tables.NONE_YET
    doc = tmp_path / "doc.md"
    doc.write_text("x\n<!-- evidence:runs -->\nold\n<!-- /evidence:runs -->\n")
    assert "runs" in evidence_tables.stale(doc.read_text(), made)
    filled = evidence_tables.fill(doc.read_text(), made)
    assert "old" not in filled and "runs" not in evidence_tables.stale(filled, made)


def test_the_benchmark_tables_are_made_from_the_committed_results():
    import results_tables
    for doc, which in results_tables.DOCS:
        made = results_tables.tables(which)
        assert results_tables.stale(doc.read_text(), made, "results") == [], \
            f"{doc.name} is stale: run benchmarks/results_tables.py"
