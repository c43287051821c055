"""The state-learned protocol (benchmarks/larm_state.py, issue 48) end to end at smoke
size, and its tables: every stage runs, each run's record holds what the tables read,
and the tables are made from the committed results."""
import json
import subprocess
import sys

import pytest

from conftest import REPO, SHARED

pytest.importorskip("torch")
sys.path.insert(0, str(REPO / "benchmarks"))
import state_tables  # noqa: E402


def test_the_committed_state_tables_are_made_from_the_committed_results():
    made = state_tables.tables()
    assert state_tables.stale(state_tables.DOC.read_text(), made, state_tables.KIND) == [], \
        "docs/reproduction.md is stale: run benchmarks/state_tables.py"


@pytest.mark.slow
def test_a_quick_run_of_the_seen_protocol_scores_a_run_and_draws_its_states(tmp_path):
    if not (SHARED / "26525").is_dir():
        pytest.skip(f"real PartNet-Mobility fixtures not found at {SHARED}")
    out = tmp_path / "state"
    done = subprocess.run([sys.executable, str(REPO / "benchmarks" / "larm_state.py"),
                           "--quick", "--protocol", "seen", "--arms", "ablation", "token",
                           "--out", str(out)], cwd=REPO, capture_output=True, text=True,
                          timeout=900)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    results = out / "seen" / "results"
    token = json.loads((results / "token_20_seed0.json").read_text())
    assert token["arm"] == "token" and token["steps"] == 20 and token["seed"] == 0
    assert set(token["test"]) == {"input_state", "intermediate"}
    cf = token["counterfactual"]
    assert cf["targets"] > 0 and 0 < cf["q_chance"] <= 0.5 and cf["q_error"] >= 0
    ablation = json.loads((results / "ablation_20_seed0.json").read_text())
    assert ablation["counterfactual"]["q_gain"] == pytest.approx(0, abs=1e-9)  # blind to q
    picture = json.loads((results / "picture.json").read_text())
    assert picture["arm"] == "token" and (out / "seen" / "figures" / "state_seen.png").is_file()
    runs, baselines = state_tables.load(out / "seen", "results")
    assert set(runs) == {(20, "ablation"), (20, "token")} and baselines["test"]
    table = "\n".join(state_tables.scores_table(runs, baselines))
    assert "| 20 | token | 1 |" in table and "| - | nearest input |" in table
