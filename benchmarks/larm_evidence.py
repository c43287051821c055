"""Does the small LARM render the joint state? The evidence run (issue 33).

    .venv/bin/python benchmarks/larm_evidence.py                  # every arm, 3 seeds
    .venv/bin/python benchmarks/larm_evidence.py --quick          # a smoke run, no results
    .venv/bin/python benchmarks/larm_evidence.py --steps 3000 --per-spec 40

Four arms at one budget, three seeds each, on the procedural data of
asset_specs/larm_small.toml with a validation split (objects apart from train and
test):

    ablation    configs/larm_small_nostate.toml: no q on any token
    token       configs/larm_small.toml: q once per patch vector (LARM's code)
    token_x64   the same with model.state_scale = 64: q's weights move 64x as fast
                (what the pixel encoding's 64 copies amount to under Adam)
    pixel       q as one more image channel

The perceptual term is off in every arm: no trained VGG can be had offline here, and a
random one is no perceptual loss. Monitoring, mask thresholds (`larm calibrate`) and the
choice of the arm that goes end to end (the best last val PSNR over its seeds) use the
val split; the test split is scored once, by `artgen larm test` on every checkpoint
(the baselines and the counterfactual state test included). End to end, `artgen eval` at the models' 64 px on held-out test
objects: the oracle's views, the chosen arm's, the ablation's, and the chosen arm's
with the joint type given.

Each run writes docs/results/larm_evidence/<arm>_seed<k>.json (config, seed, steps,
training seconds, commit, its test figures and counterfactual), the baselines and the
end-to-end rows go beside them, and benchmarks/evidence_tables.py turns them into the
tables of docs/reproduction.md. Stages resume (a stage whose output exists is skipped).
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from larm_small import QUICK, ROOT, Stages, merged, toml_text  # noqa: E402

sys.path.insert(0, str(ROOT))
from artgen.scoring.baselines import BASELINES  # noqa: E402
from artgen.files import write_json  # noqa: E402
from artgen.shards.folder import BuildFolder  # noqa: E402

ARMS = {"ablation": ("larm_small_nostate", {}),
        "token": ("larm_small", {}),
        "token_x64": ("larm_small", {"model": {"state_scale": 64.0}}),
        "pixel": ("larm_small", {"model": {"state_encoding": "pixel"}})}
RESULTS = ROOT / "docs" / "results" / "larm_evidence"


def commit() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, text=True,
                              capture_output=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def run_name(arm: str, seed: int) -> str:
    return f"{arm}_seed{seed}"


def last_val_psnr(run: Path) -> float | None:
    """The run's last held-out PSNR (training monitors the val split)."""
    lines = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    return next((m["heldout_psnr"] for m in reversed(lines) if "heldout_psnr" in m), None)


def choose_arm(val_psnr: dict[str, float], arms: list[str]) -> str:
    """The state-encoding arm with the best mean last val PSNR over its seeds: the arm
    that goes end to end (chosen on val, never on test)."""
    def score(arm):
        got = [v for name, v in val_psnr.items() if name.startswith(arm + "_seed")]
        return sum(got) / len(got)
    return max((a for a in arms if a != "ablation"), key=score)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=ROOT / "runs" / "larm_evidence")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--arms", nargs="+", default=list(ARMS), choices=list(ARMS))
    parser.add_argument("--steps", type=int, default=1000)
    parser.add_argument("--per-spec", type=int, default=20,
                        help="procedural objects per built-in category")
    parser.add_argument("--val-share", type=float, default=0.15)
    parser.add_argument("--parallel", type=int, default=2,
                        help="trainings at once, one thread each")
    parser.add_argument("--test-samples", type=int, default=24)
    parser.add_argument("--grid", type=int, default=6,
                        help="q values of the counterfactual grid over [0, 1]")
    parser.add_argument("--grid-targets", type=int, default=4,
                        help="intermediate targets per sample in the counterfactual test")
    parser.add_argument("--eval-objects", type=int, default=1)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--quick", action="store_true",
                        help="a smoke run of every stage; writes no results")
    args = parser.parse_args()
    out = args.out.resolve()
    (out / "inputs").mkdir(parents=True, exist_ok=True)
    stages = Stages(out)
    results = out / "results" if args.quick else RESULTS
    w = ["--workers", str(args.workers), "--no-progress"]

    recipe = out / "inputs" / "data.toml"
    data_over = {"objects": {"per_spec": 2 if args.quick else args.per_spec},
                 "split": {"val_share": args.val_share}}
    if args.quick:
        data_over["variants"] = QUICK["larm_small"]["variants"]
    recipe.write_text(toml_text(merged(ROOT / "asset_specs" / "larm_small.toml", data_over)))
    stages.run("build data", "build", recipe, "--out", out / "data", *w)

    steps = 20 if args.quick else args.steps
    common = {"optim": {"steps": steps, "warmup_steps": min(150, steps // 10)},
              "loss": {"perceptual": 0.0},
              "log": {"eval_split": "val", "eval_every": max(10, steps // 6),
                      "checkpoint_every": max(10, steps // 6), "samples_every": 0}}
    runs: dict[str, Path] = {}
    for seed in args.seeds:
        for arm in args.arms:
            source, over = ARMS[arm]
            path = out / "inputs" / f"{run_name(arm, seed)}.toml"
            table = merged(ROOT / "configs" / f"{source}.toml", over, common)
            path.write_text(toml_text({**table, "seed": seed}))
            runs[run_name(arm, seed)] = path
    names, lasts = list(runs), {}
    for start in range(0, len(names), args.parallel):
        wave = []
        for name in names[start:start + args.parallel]:
            lasts[name] = out / name / "checkpoints" / f"step_{steps:08d}.pt"
            wave.append(stages.start(f"train {name}", "larm", "train", runs[name], "--build",
                                     out / "data", "--out", out / name, "--no-progress",
                                     done=lasts[name], env={"OMP_NUM_THREADS": "1"}))
        for job in wave:
            stages.finish(job)
    ckpts = []
    for name in names:
        calibrated = out / name / "checkpoints" / "calibrated.pt"
        stages.run(f"calibrate {name}", "larm", "calibrate", lasts[name], "--build",
                   out / "data", "--split", "val", "--out", calibrated, done=calibrated)
        ckpts.append(calibrated)
    stages.run("score test", "larm", "test", *ckpts, "--build", out / "data", "--split",
               "test", "--samples", 1 if args.quick else args.test_samples, "--grid",
               args.grid, "--grid-targets", args.grid_targets, "--out", out / "test",
               done=out / "test" / "heldout.json")
    test = json.loads((out / "test" / "heldout.json").read_text())
    val_psnr = {name: last_val_psnr(out / name) for name in names}
    chosen = choose_arm(val_psnr, args.arms) if len(args.arms) > 1 else args.arms[0]

    results.mkdir(parents=True, exist_ok=True)
    manifest = BuildFolder(out / "data").manifest()
    data = {"recipe": "asset_specs/larm_small.toml", **data_over,
            "samples": {s: v["samples"] for s, v in manifest.splits.items()},
            "test_samples_scored": test["samples"]}
    for name in names:
        arm, seed = name.rsplit("_seed", 1)
        run = json.loads((out / name / "run.json").read_text())
        write_json(results / f"{name}.json", {
            "arm": arm, "seed": int(seed), "steps": steps, "commit": commit(),
            "config": run.get("config"), "train_seconds": stages.record[f"train {name}"][
                "seconds"] if f"train {name}" in stages.record else None,
            "val_psnr_last": val_psnr[name],
            "data": data,
            "test": {g: test["groups"][g][name] for g in test["groups"]},
            "counterfactual": test["counterfactual"][name]})
    write_json(results / "baselines.json", {
        "commit": commit(), "data": data,
        "test": {b: {g: test["groups"][g][b] for g in test["groups"]} for b in BASELINES},
        "targets": {g: test["groups"][g]["targets"] for g in test["groups"]}})

    objects, joints = end_to_end_objects(out / "data", args.eval_objects)
    first = args.seeds[0]
    sources = {"oracle": [], f"{chosen}": ["--checkpoint", out / run_name(chosen, first) /
                                           "checkpoints" / "calibrated.pt"],
               "ablation": ["--checkpoint", out / run_name("ablation", first) /
                            "checkpoints" / "calibrated.pt"]}
    sources[f"{chosen}, type given"] = sources[chosen] + ["--joint-type", "given"]
    rows = {}
    for label, extra in sources.items():
        if label == "ablation" and "ablation" not in args.arms:
            continue
        folder = out / ("eval_" + label.replace(", ", "_").replace(" ", "_"))
        stages.run(f"eval {label}", "eval", *objects, *joints, "--size", 64, "--points",
                   5000 if args.quick else 20000, *extra, "--out", folder,
                   done=folder / "results.json")
        got = json.loads((folder / "results.json").read_text())
        rows[label] = {"table": got["table"], "objects": [str(o.name) for o in objects]}
    write_json(results / "end_to_end.json", {"commit": commit(), "chosen_arm": chosen,
                                             "seed": first, "size": 64, "rows": rows})
    print(f"\nresults in {results}; tables: .venv/bin/python benchmarks/evidence_tables.py")


def end_to_end_objects(build: Path, limit: int) -> tuple[list[Path], list[str]]:
    """Up to `limit` test-split objects of different categories, and `--joint` options
    naming each one's first target joint."""
    picked: dict[str, dict] = {}
    for o in BuildFolder(build).manifest().objects:
        if o["split"] == "test" and not o["error"] and o["joints"] \
                and o["category"] not in picked and len(picked) < limit:
            picked[o["category"]] = o
    return ([build / "objects" / o["name"] for o in picked.values()],
            [f"--joint={o['name']}:{o['joints'][0]}" for o in picked.values()])


if __name__ == "__main__":
    main()
