"""`artgen larm test` of a released-size model on a 512 px paired build, on this CPU.

    .venv/bin/python benchmarks/larm_released_test.py     # about 15 minutes on 2 cores
        -> docs/results/larm_released_test.json; docs/larm.md's table: results_tables.py

The model is LARM's released shape (`artgen.larm.official.official_model`: 768 wide,
12 layers, MLP 4096, patch 8, 16 heads) with seeded random weights, saved as
`artgen larm convert` saves a converted checkpoint; only its cost is measured, so its
weights do not matter. The build is asset_specs/larm_paired.toml shrunk to one
procedural table at 3 states (32 cameras each, 512 px, pyrender). The test is capped
as a person on a CPU would cap it: one sample, one target (`--targets 1`: the first of
its views, at an input state, so no counterfactual test), under `--max-minutes 30`.
Recorded:
the wall time of the whole command, the predictions it made (the progress bar's
count), seconds per prediction, whether it stopped early.
"""
from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from larm_official import make_build  # noqa: E402   (the same shrunk recipe)

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "docs" / "results" / "larm_released_test.json"
SIZE, BUDGET_MIN = 512, 30


def make_checkpoint(path: Path) -> int:
    """A released-size model of seeded random weights, as a converted checkpoint."""
    from artgen.larm import checkpoint, official
    from artgen.larm.model import LARM
    torch.manual_seed(0)
    model = LARM(official.official_model())
    checkpoint.save(path, {"model": model.state_dict(),
                           "config": official.official_config(size=SIZE).record(),
                           "step": 0, "provenance": {"source": "random, seed 0"}})
    return sum(p.numel() for p in model.parameters())


def main() -> int:
    from artgen.host import machine
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        started = time.perf_counter()
        build = make_build(tmp, SIZE, test_share=1.0)
        build_s = time.perf_counter() - started
        parameters = make_checkpoint(tmp / "released.pt")
        command = [sys.executable, "-m", "artgen.cli", "larm", "test", str(tmp / "released.pt"),
                   "--build", str(build), "--split", "test", "--samples", "1", "--targets",
                   "1", "--grid", "2", "--max-minutes", str(BUDGET_MIN), "--out",
                   str(tmp / "test")]
        started = time.perf_counter()
        run = subprocess.run(command, capture_output=True, text=True)
        test_s = time.perf_counter() - started
        if run.returncode:
            print(run.stderr[-2000:], file=sys.stderr)
            return 1
        result = json.loads((tmp / "test" / "heldout.json").read_text())
        bar = [line for line in run.stderr.replace("\r", "\n").splitlines()
               if "larm test" in line]
    targets = sum(g["targets"] for g in result["groups"].values())
    counterfactual = result["counterfactual"]["released"]["targets"]
    predictions = targets + counterfactual * result["caps"]["grid"]
    out = {"machine": machine(), "image_size": SIZE, "parameters": parameters,
           "tokens_per_target": (SIZE // 8) ** 2 * 7, "build_seconds": round(build_s, 1),
           "command": "artgen larm test CKPT --build BUILD --split test --samples 1 "
                      f"--targets 1 --grid 2 --max-minutes {BUDGET_MIN}",
           "test_seconds": round(test_s, 1), "predictions": predictions,
           "seconds_per_prediction": round(test_s / max(predictions, 1), 1),
           "samples": result["samples"], "stopped": result["stopped"],
           "caps": result["caps"], "progress_last": bar[-1].strip() if bar else None}
    RESULTS.write_text(json.dumps(out, indent=1) + "\n")
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
