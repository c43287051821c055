"""Can artgen's trainer teach the small LARM to render a joint state? (issue 48)

    .venv/bin/python benchmarks/larm_state.py                      # both protocols
    .venv/bin/python benchmarks/larm_state.py --protocol seen      # one of them
    .venv/bin/python benchmarks/larm_state.py --quick              # a smoke run, no results

Two protocols, three seeds per arm, at 32x32 (patch 8: 16 tokens a view, 0.15 s a
step on one core, 0.18 s with two at once beside other work: 6,000 steps take about
18 minutes):

    seen    many variants of two real PartNet-Mobility objects (26525, a table's drawer,
            prismatic; 7310, a microwave's door, revolute) for training; validation and
            test on new variants of the same two objects (other variant seeds: new
            per-axis scales, textures, cameras and states). Can the model render a state
            of an object it has seen?
    curve   unseen procedural objects (asset_specs/larm_small.toml, split by object) at
            three budgets (1k, 3k and 6k steps; the official arm at 3k only): do more
            steps buy state rendering?

Arms (every one with artgen's optimiser for the budget and no perceptual term, since no
trained VGG can be had offline and a random one is no perceptual loss):

    ablation   configs/larm_small_nostate.toml: no q on any token
    token      configs/larm_small.toml: artgen's defaults (q once per patch vector)
    official   configs/larm_official.toml's model and loss (16 heads, MLP 16/3 of the
               width, q/k norm eps, its init, depth over [0, 5], plain BCE) at
               larm_small's width and depth

Each run is trained, its mask thresholds fitted on the validation split (`larm
calibrate`), scored on the validation split (the choice of the arm shown in the
pictures: best intermediate-state PSNR over its seeds at the largest budget) and on the
test split once (`larm test`: the held-out groups and the counterfactual state test),
and written at once to docs/results/larm_state/<protocol>/<arm>_<steps>_seed<k>.json,
so a stopped run keeps what it finished; benchmarks/state_tables.py turns them into the
tables of docs/reproduction.md. Pictures: the chosen arm's views at q = 0, 0.25, 0.5,
0.75, 1 beside the truth for one test object of a paired build (docs/figures/).
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from larm_evidence import commit  # noqa: E402
from larm_small import ROOT, SHARED, Stages, merged, toml_text  # noqa: E402

sys.path.insert(0, str(ROOT))
from artgen.files import write_json  # noqa: E402
from artgen.scoring.baselines import BASELINES  # noqa: E402

RESULTS = ROOT / "docs" / "results" / "larm_state"
FIGURES = ROOT / "docs" / "figures"
SIZE = 32
SEEN_IDS = ["26525", "7310"]
WIDTH = 192                     # configs/larm_small.toml's width
OFFICIAL = {"model": {"heads": 16, "mlp_width": WIDTH * 16 // 3, "qk_eps": 1e-5,
                      "init": "official", "depth_range": [0.0, 5.0]},
            "loss": {"fg_balanced": False, "part_box": "plain"}}
ARMS = {"ablation": ("larm_small_nostate", {}),
        "token": ("larm_small", {}),
        "official": ("larm_small", OFFICIAL)}
#: protocol -> budget -> arms: the official arm beside the others where it is a question
#: (seen objects; unseen at 3k), the 6k runs for the two that answer the curve's
BUDGETS = {"seen": {3000: list(ARMS)},
           "curve": {1000: ["ablation", "token"], 3000: list(ARMS),
                     6000: ["ablation", "token"]}}
CAMERA = {"width": SIZE, "height": SIZE}


def seen_recipes(per_joint: int) -> dict[str, dict]:
    """The seen protocol's builds: train, val and test variants of the same two objects
    (one recipe seed each, so every draw differs), and a paired build for the pictures."""
    base = {"objects": {"source": "partnet", "data_root": str(SHARED), "ids": SEEN_IDS},
            "joints": {"types": ["revolute", "prismatic"]},
            "variants": {"scale_range": [0.6, 1.6], "texture_swap_prob": 0.5,
                         "textures": "procedural"},
            "plan": {"mode": "mixed", "views": 32, "endpoint_share": 0.25,
                     "camera": CAMERA},
            "render": {"backend": "pyrender"}, "shards": {"samples_per_shard": 16}}
    paired = {"mode": "paired", "views": 8, "states": [0.0, 0.25, 0.5, 0.75, 1.0],
              "camera": CAMERA}

    def recipe(name, seed, variants, split, plan=None):
        return {**base, "name": name, "seed": seed, "split": split,
                "variants": {**base["variants"], "per_joint": variants},
                "plan": plan or base["plan"]}
    return {"data": recipe("seen_train", 0, per_joint, {"test_share": 0.0}),
            "val": recipe("seen_val", 1, max(2, per_joint // 12),
                          {"test_share": 0.0, "val_share": 1.0}),
            "test": recipe("seen_test", 2, max(2, per_joint // 6), {"test_share": 1.0}),
            "paired": recipe("seen_paired", 3, 1, {"test_share": 1.0}, paired)}


def curve_recipes(per_spec: int) -> dict[str, dict]:
    """The curve protocol's builds: larm_small.toml at 32 px with a validation split
    (train, val and test objects apart), and its paired strips build (other seeds)."""
    data = merged(ROOT / "asset_specs" / "larm_small.toml",
                  {"objects": {"per_spec": per_spec},
                   "split": {"test_share": 0.2, "val_share": 0.15}})
    data["plan"]["camera"] = CAMERA
    paired = merged(ROOT / "asset_specs" / "larm_small_strips.toml")
    paired["plan"]["camera"] = CAMERA
    return {"data": data, "paired": paired}


def quick(recipes: dict[str, dict]) -> dict[str, dict]:
    """--quick: a few variants (enough for a batch of 4 to train on) and two objects a
    procedural spec."""
    for part, r in recipes.items():
        r["variants"]["per_joint"] = 2 if part == "data" else 1
        if r["objects"]["source"] == "procedural" and r["objects"].get("per_spec", 1) > 2:
            r["objects"]["per_spec"] = 2
            r["objects"]["specs"] = ["microwave", "storage_furniture"]
    return recipes


def run_name(arm: str, steps: int, seed: int) -> str:
    return f"{arm}_{steps}_seed{seed}"


def config(arm: str, steps: int, seed: int, eval_split: str | None) -> dict:
    """The arm's training config for `steps` (monitoring on the build's val split when
    it has one)."""
    source, over = ARMS[arm]
    every = max(10, steps // 6)
    common = {"data": {"size": SIZE},
              "optim": {"steps": steps, "warmup_steps": min(150, steps // 10)},
              "loss": {"perceptual": 0.0},
              "log": {"eval_split": eval_split or "val",
                      "eval_every": every if eval_split else 0,
                      "checkpoint_every": every, "samples_every": 0}}
    return {**merged(ROOT / "configs" / f"{source}.toml", over, common), "seed": seed}


def intermediate(heldout: Path, name: str) -> dict:
    return json.loads(heldout.read_text())["groups"]["intermediate"][name]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=ROOT / "runs" / "larm_state")
    parser.add_argument("--protocol", nargs="+", choices=list(BUDGETS), default=list(BUDGETS))
    parser.add_argument("--arms", nargs="+", choices=list(ARMS), default=list(ARMS),
                        help="only these arms (of those each budget trains)")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--steps", type=int, nargs="+",
                        help="only these budgets (seen: 3000; curve: 1000 3000 6000)")
    parser.add_argument("--per-joint", type=int, default=150,
                        help="seen: training variants of each object's joint")
    parser.add_argument("--per-spec", type=int, default=20,
                        help="curve: procedural objects per built-in category")
    parser.add_argument("--parallel", type=int, default=2,
                        help="trainings at once, one thread each")
    parser.add_argument("--test-samples", type=int, default=24)
    parser.add_argument("--grid", type=int, default=6)
    parser.add_argument("--grid-targets", type=int, default=4)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--quick", action="store_true",
                        help="a smoke run of every stage (one seed, 20 steps); writes no "
                             "results")
    args = parser.parse_args()
    for protocol in args.protocol:
        run_protocol(protocol, args)


def run_protocol(protocol: str, args) -> None:
    out = (args.out / protocol).resolve()
    (out / "inputs").mkdir(parents=True, exist_ok=True)
    stages = Stages(out)
    results = out / "results" if args.quick else RESULTS / protocol
    figures = out / "figures" if args.quick else FIGURES
    recipes = seen_recipes(args.per_joint) if protocol == "seen" else \
        curve_recipes(args.per_spec)
    if args.quick:
        recipes = quick(recipes)
    builds = {}
    for part, recipe in recipes.items():
        path = out / "inputs" / f"{part}.toml"
        path.write_text(toml_text(recipe))
        builds[part] = out / part
        stages.run(f"build {part}", "build", path, "--out", builds[part], "--workers",
                   args.workers, "--no-progress")
    val_build = builds.get("val", builds["data"])
    test_build = builds.get("test", builds["data"])
    samples = 2 if args.quick else args.test_samples
    scoring = ["--grid", 3 if args.quick else args.grid, "--grid-targets", args.grid_targets]

    baselines = out / "baselines"
    stages.run("score baselines", "larm", "test", "--build", test_build, "--split", "test",
               "--samples", samples, *scoring, "--out", baselines,
               done=baselines / "heldout.json")
    results.mkdir(parents=True, exist_ok=True)
    test = json.loads((baselines / "heldout.json").read_text())
    write_json(results / "baselines.json", {
        "commit": commit(), "protocol": protocol, "samples": test["samples"],
        "test": {b: {g: test["groups"][g][b] for g in test["groups"]} for b in BASELINES},
        "targets": {g: test["groups"][g]["targets"] for g in test["groups"]}})

    plan = {20: list(ARMS)} if args.quick else BUDGETS[protocol]
    budgets = [b for b in plan if args.quick or not args.steps or b in args.steps]
    seeds = args.seeds[:1] if args.quick else args.seeds
    names = [(arm, steps, seed) for steps in budgets for seed in seeds for arm in plan[steps]
             if arm in args.arms]
    pending = [n for n in names if not (results / f"{run_name(*n)}.json").is_file()]
    running: list = []                  # (name, its training stage), `parallel` at most

    def train(arm: str, steps: int, seed: int):
        name = run_name(arm, steps, seed)
        path = out / "inputs" / f"{name}.toml"
        path.write_text(toml_text(config(arm, steps, seed,
                                         "val" if "val" not in builds else None)))
        return stages.start(
            f"train {name}", "larm", "train", path, "--build", builds["data"], "--out",
            out / name, "--no-progress", env={"OMP_NUM_THREADS": "1"},
            done=out / name / "checkpoints" / f"step_{steps:08d}.pt")

    while pending or running:           # a finished training makes room for the next
        while pending and len(running) < args.parallel:
            n = pending.pop(0)
            running.append((n, train(*n)))
        while not (finished := [r for r in running if r[1] is None
                                or r[1].process.poll() is not None]):
            time.sleep(5)
        n, job = finished[0]
        running.remove(finished[0])
        stages.finish(job)
        score_run(stages, out, results, protocol, *n, val_build, test_build, samples,
                  scoring)
    picture(stages, out, results, figures, protocol, max(budgets), builds["paired"])


def score_run(stages: Stages, out: Path, results: Path, protocol: str, arm: str, steps: int,
              seed: int, val_build: Path, test_build: Path, samples: int, scoring) -> None:
    """Calibrate one run on val, score it on val and on test, write its record."""
    name = run_name(arm, steps, seed)
    run = out / name
    calibrated = run / "checkpoints" / "calibrated.pt"
    stages.run(f"calibrate {name}", "larm", "calibrate", run / "checkpoints" /
               f"step_{steps:08d}.pt", "--build", val_build, "--split", "val", "--out",
               calibrated, done=calibrated)
    for split, build in (("val", val_build), ("test", test_build)):
        folder = run / f"score_{split}"
        extra = scoring if split == "test" else ["--grid", 2, "--grid-targets", 1]
        stages.run(f"score {split} {name}", "larm", "test", calibrated, "--build", build,
                   "--split", split, "--samples", samples, *extra, "--out", folder,
                   done=folder / "heldout.json")
    test = json.loads((run / "score_test" / "heldout.json").read_text())
    record = json.loads((run / "run.json").read_text())
    write_json(results / f"{name}.json", {
        "protocol": protocol, "arm": arm, "steps": steps, "seed": seed, "commit": commit(),
        "config": record.get("config"),
        "train_seconds": stages.record.get(f"train {name}", {}).get("seconds"),
        "samples": test["samples"],
        "val": {"intermediate": intermediate(run / "score_val" / "heldout.json", name)},
        "test": {g: test["groups"][g][name] for g in test["groups"]},
        "counterfactual": test["counterfactual"][name]})


def picture(stages: Stages, out: Path, results: Path, figures: Path, protocol: str,
            steps: int, paired: Path) -> None:
    """The arm with the best mean val intermediate PSNR at `steps` (over its seeds):
    its first seed's views of one paired test object beside the truth."""
    records = [json.loads(p.read_text()) for p in results.glob(f"*_{steps}_seed*.json")]
    arms = {r["arm"] for r in records if r["arm"] != "ablation"}
    if not arms:
        return

    def val_psnr(arm):
        got = [r["val"]["intermediate"]["psnr"] for r in records if r["arm"] == arm]
        return sum(got) / len(got)
    best = max(sorted(arms), key=val_psnr)
    seed = min(r["seed"] for r in records if r["arm"] == best)
    calibrated = out / run_name(best, steps, seed) / "checkpoints" / "calibrated.pt"
    folder = out / f"strips_{best}_{steps}"
    stages.run(f"strips {best}", "larm", "test", calibrated, "--build", paired,
               "--samples", 1, "--grid", 2, "--strips", 1, "--out", folder,
               done=folder / "heldout.json")
    from PIL import Image
    strip = Image.open(sorted(folder.rglob("*.png"))[0])
    figures.mkdir(parents=True, exist_ok=True)     # 32 px views, drawn 3x to be seen
    strip.resize((strip.width * 3, strip.height * 3), Image.Resampling.NEAREST).save(
        figures / f"state_{protocol}.png")
    write_json(results / "picture.json", {"arm": best, "steps": steps, "seed": seed,
                                          "chosen_by": "val intermediate PSNR",
                                          "val_psnr": {a: val_psnr(a) for a in sorted(arms)},
                                          "figure": f"docs/figures/state_{protocol}.png"})


if __name__ == "__main__":
    main()
