"""The small-scale LARM reproduction (issue 18): data, two trainings, the held-out
table, curves, strips and end-to-end reconstruction, at the scale of a 2-core CPU.

    .venv/bin/python benchmarks/larm_small.py                 # about 2 h 10 min here
    .venv/bin/python benchmarks/larm_small.py --quick         # a 5-minute smoke run
    .venv/bin/python benchmarks/larm_small.py --seeds 0 1     # + both trainings, seed 1;
                                                              # a table per seed at the end
    .venv/bin/python benchmarks/larm_small.py --memorise      # trained-on objects instead
    .venv/bin/python benchmarks/larm_small.py --steps 8000    # both trainings, 2.7x as long
    .venv/bin/python benchmarks/larm_small.py --together      # the two trainings at once
    .venv/bin/python benchmarks/larm_small.py --state-encoding pixel  # q as a pixel channel

Every stage is an `artgen` command (printed before it runs, with its wall time after)
and is skipped or resumed when its output exists, so a stopped run goes on where it
was. In --out (default runs/larm_small):

    data/ real/ strips/      builds: procedural train + test split (asset_specs/
                             larm_small.toml), the shared PartNet-Mobility objects
                             (larm_small_real.toml), paired views for the strips
    model/ nostate/          training runs: configs/larm_small.toml and the same with
                             the joint state left out (larm_small_nostate.toml);
                             checkpoints/calibrated.pt: the last one with its mask
                             thresholds fitted on 8 training samples (`larm calibrate`),
                             which the tests and `artgen eval` use
    model_seed1/ ...         with --seeds, the trainings again with another seed
    model_6000/ ...          with --steps, the trainings (and their tables, eval/) for
                             that many steps; with both, model_6000_seed1/ ...
    model_pixel/ ...         with --state-encoding pixel, the model (and its tables,
                             curves and eval/) with q as an image channel (with
                             --memorise: memorised_model_pixel/, memorised_pixel/); the
                             ablation, which has no q, is the same run as without it
    test/ test_real/         `artgen larm test` tables (heldout.txt/.json), the state
                             response (on strips/), strips; test_seed1/ ... per seed
    curves.png               loss and train/held-out PSNR against step
    eval/ eval_real/         `artgen eval --checkpoint` on held-out objects
    memorised_model/ memorised_nostate/ memorised/ curves_memorised.png
                             --memorise: both configs trained on strips/ (10 samples),
                             and their table, state response and strips on those samples
    summary.json             each stage's command and seconds (of its last run)
"""
from __future__ import annotations

import argparse
import json
import math
import os
import shlex
import statistics
import subprocess
import sys
import time
import tomllib
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared" / "partnet_mobility"
sys.path.insert(0, str(ROOT))

from artgen.shards.folder import BuildFolder  # noqa: E402
from artgen.files import write_json  # noqa: E402

QUICK = {   # what --quick changes: a few objects, a few steps
    "larm_small": {"objects": {"per_spec": 2}, "variants": {"per_joint": 1}},
    "larm_small_strips": {"objects": {"specs": ["microwave", "refrigerator",
                                              "storage_furniture"]}},  # 5 samples
    "larm_small_real": {"objects": {"ids": ["7128", "40147"]}},
    "config": {"optim": {"steps": 20, "warmup_steps": 5}, "loss": {"perceptual_from": 10},
               "log": {"every": 5, "eval_every": 10, "checkpoint_every": 10}},
}
# --memorise: both models trained on the strips build's samples (all in its test split),
# then scored on those same samples: can the model render the state of objects it has
# seen many times? 1,500 steps of 4 is 600 passes over the 10 samples.
MEMORISE = {"data": {"split": "test"}, "optim": {"steps": 1500},
            "loss": {"perceptual_from": 1200}, "log": {"eval_samples": 10}}


def toml_text(table: dict) -> str:
    """A recipe or config table written back as TOML (values are numbers, strings,
    booleans and lists of them)."""
    def value(v):
        return json.dumps(v) if not isinstance(v, bool) else str(v).lower()
    lines = [f"{k} = {value(v)}" for k, v in table.items() if not isinstance(v, dict)]
    for name, sub in table.items():
        if isinstance(sub, dict):
            inner = {k: v for k, v in sub.items() if not isinstance(v, dict)}
            lines += ["", f"[{name}]"] + [f"{k} = {value(v)}" for k, v in inner.items()]
            for k, v in sub.items():
                if isinstance(v, dict):
                    lines += ["", f"[{name}.{k}]"] + [f"{a} = {value(b)}" for a, b in v.items()]
    return "\n".join(lines) + "\n"


def suffix(seed: int, steps: int | None = None) -> str:
    """What a seed and a --steps add to run and table folder names (seed 0 and the
    configs' own steps add nothing)."""
    return (f"_{steps}" if steps else "") + (f"_seed{seed}" if seed else "")


def step_over(path: Path, steps: int | None) -> dict:
    """--steps as config values: that many steps, the perceptual term for as many
    final steps as the config gives it (it doubles a step's time)."""
    if not steps:
        return {}
    optim, loss = (tomllib.loads(path.read_text())[t] for t in ("optim", "loss"))
    return {"optim": {"steps": steps},
            "loss": {"perceptual_from": max(0, steps - optim["steps"] + loss["perceptual_from"])}}


def merged(path: Path, *overs: dict) -> dict:
    """The TOML file's tables with each of `overs` (table -> values) applied in turn."""
    table = tomllib.loads(path.read_text())
    for over in overs:
        for name, values in over.items():
            table.setdefault(name, {}).update(values)
    return table


@dataclass
class Job:
    """A started stage: its name, command as printed, start time and process."""
    name: str
    command: str
    t0: float
    process: subprocess.Popen


class Stages:
    """Runs `artgen` commands in order, printing each and its time; records both."""

    def __init__(self, out: Path):
        self.out, path = out, out / "summary.json"
        self.record = json.loads(path.read_text()) if path.is_file() else {}

    def start(self, name: str, *args: str, done: Path | None = None,
              env: dict[str, str] | None = None) -> Job | None:
        """Start `artgen args` (with `env` added to the environment) unless `done`, the
        stage's last output, exists; what `finish` waits on."""
        command = ["artgen", *map(str, args)]
        if done is not None and done.exists():
            print(f"\n== {name}: done ({done} exists)", flush=True)
            return None
        prefix = "".join(f"{k}={v} " for k, v in (env or {}).items())
        print(f"\n== {name}: {prefix}{shlex.join(command)}", flush=True)
        process = subprocess.Popen([sys.executable, "-m", "artgen.cli", *map(str, args)],
                                   cwd=ROOT, env={**os.environ, **(env or {})})
        return Job(name, prefix + shlex.join(command), time.perf_counter(), process)

    def finish(self, job: Job | None) -> None:
        """Wait for a started stage; record its command and seconds."""
        if job is None:
            return
        if job.process.wait():
            raise subprocess.CalledProcessError(job.process.returncode, job.command)
        seconds = time.perf_counter() - job.t0
        print(f"== {job.name}: {seconds:.0f} s", flush=True)
        self.record[job.name] = {"command": job.command, "seconds": round(seconds, 1)}
        write_json(self.out / "summary.json", self.record)

    def run(self, name: str, *args: str, done: Path | None = None) -> None:
        """Run `artgen args` unless `done` (the stage's last output) exists."""
        self.finish(self.start(name, *args, done=done))


def eval_targets(build: Path, limit: int) -> tuple[list[Path], list[str]]:
    """Up to `limit` test-split objects of a build, one per category, that share a
    target joint name (one `artgen eval --joint NAME` for all of them), and that
    name: `artgen eval` reconstructs a joint in about a minute here."""
    folder = BuildFolder(build)
    category = {o["name"]: o["category"] for o in folder.manifest().objects}
    entries = sorted(folder.index("test"), key=lambda e: e.key)
    names = [e.joint for e in entries]
    joint = max(sorted(set(names)), key=names.count)
    picked: dict[str, str] = {}
    for e in entries:
        if e.joint == joint and category[e.object] not in picked and len(picked) < limit:
            picked[category[e.object]] = e.object
    return [build / "objects" / o for o in picked.values()], [joint]


def train_and_calibrate(stages: Stages, out: Path, folders: dict[str, Path], build: Path,
                        split: str, together: bool = False) -> list[Path]:
    """Train each config into out/<folder> on `build` (`together`: all at once, one
    thread each), then fit each last checkpoint's mask thresholds on `split`; the
    calibrated checkpoints, in order."""
    lasts, jobs = {}, []
    for folder, path in folders.items():
        steps = tomllib.loads(path.read_text())["optim"]["steps"]
        lasts[folder] = out / folder / "checkpoints" / f"step_{steps:08d}.pt"
        job = stages.start(f"train {folder}", "larm", "train", path, "--build", build,
                           "--out", out / folder, "--no-progress", done=lasts[folder],
                           env={"OMP_NUM_THREADS": "1"} if together else None)
        if together:
            jobs.append(job)
        else:
            stages.finish(job)
    try:
        for job in jobs:
            stages.finish(job)
    finally:                    # a failed training leaves the others to end as they will
        for job in filter(None, jobs):
            job.process.wait()
    ckpts = []
    for folder, last in lasts.items():
        run = out / folder
        calibrated = run / "checkpoints" / "calibrated.pt"
        stages.run(f"calibrate {folder}", "larm", "calibrate", last, "--build", build,
                   "--split", split, "--out", calibrated, done=calibrated)
        ckpts.append(calibrated)
    return ckpts


def memorised(stages: Stages, out: Path, folders: dict[str, Path], tag: str,
              together: bool) -> None:
    """--memorise: train and calibrate on the strips build, score on the same samples
    (out/memorised<tag>/), curves in out/curves_memorised<tag>.png."""
    ckpts = train_and_calibrate(stages, out, folders, out / "strips", "test", together)
    table = out / f"memorised{tag}"
    stages.run(f"test memorised{tag}", "larm", "test", *ckpts, "--build", out / "strips",
               "--split", "test", "--strips", 4, "--out", table,
               done=table / "heldout.json")
    stages.run(f"curves memorised{tag}", "larm", "curves", *(out / f for f in folders),
               "--out", out / f"curves_memorised{tag}.png")
    print("\n" + (table / "heldout.txt").read_text())


def seed_table(out: Path, name: str, seeds: list[int], variant: str,
               steps: int | None) -> str:
    """The model against the ablation per seed and on average (model minus ablation, ±
    the standard error over seeds: the training's own randomness), from each seed's
    `name` table (test, test_real), for each group and measure; '' when a seed's table
    is missing."""
    from artgen.scoring.heldout import GROUPS, METRICS
    tables = {}
    for seed in seeds:
        path = out / f"{name}{variant}{suffix(seed, steps)}" / "heldout.json"
        if not path.is_file():
            return ""
        groups = json.loads(path.read_text())["groups"]
        tables[seed] = {g: (groups[g][f"model{variant}{suffix(seed, steps)}"],
                            groups[g][f"nostate{suffix(seed, steps)}"]) for g in GROUPS}
    head = " ".join(f"{f'seed {s}: model  ablation   diff':>30s}" for s in seeds)
    lines = [f"{name}: model{variant} against the ablation, {len(seeds)} seeds",
             f"{'group':<13s}{'measure':<10s}{head} {'mean diff ± se':>16s}"]
    for g in GROUPS:
        for m in METRICS:
            cells, diffs = [], []
            for seed in seeds:
                model, ablation = (row[m] for row in tables[seed][g])
                diffs.append(model - ablation)
                cells.append(f"{model:>14.4f} {ablation:>8.4f} {diffs[-1]:>+6.3f}")
            se = statistics.stdev(diffs) / math.sqrt(len(diffs))
            lines.append(f"{g:<13s}{m:<10s}" + " ".join(cells)
                         + f" {statistics.fmean(diffs):>+9.3f}±{se:.3f}")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=ROOT / "runs" / "larm_small")
    parser.add_argument("--quick", action="store_true", help="a smoke run of every stage")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--data-root", type=Path, default=SHARED,
                        help="PartNet-Mobility objects for the real held-out set")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0],
                        help="train and test both models once per seed (the first "
                             "seed's models also go through `artgen eval`)")
    parser.add_argument("--eval-objects", type=int, default=2,
                        help="held-out objects (one per category) for `artgen eval`")
    parser.add_argument("--memorise", action="store_true",
                        help="instead: train both models on the strips build's 10 samples "
                             "and score them on those (about 25 min here)")
    parser.add_argument("--together", action="store_true",
                        help="train the two configs at once, one thread each (on 2 CPU "
                             "cores 1.33x the throughput of one after the other)")
    parser.add_argument("--state-encoding", choices=["token", "pixel"], default="token",
                        help="how q enters the model's tokens: once per patch (LARM's "
                             "code, the config's) or as an image channel (folders get "
                             "_pixel)")
    parser.add_argument("--steps", type=int, default=None,
                        help="train for this many steps instead of the configs' 3,000 (run "
                             "and table folders get _STEPS)")
    args = parser.parse_args()
    out = args.out.resolve()
    (out / "inputs").mkdir(parents=True, exist_ok=True)
    stages = Stages(out)

    def recipe(name: str) -> Path:
        path = out / "inputs" / f"{name}.toml"
        over = QUICK.get(name, {}) if args.quick else {}
        path.write_text(toml_text(merged(ROOT / "asset_specs" / f"{name}.toml", over)))
        return path

    def config(name: str, seed: int, tag: str = "", over: dict | None = None) -> Path:
        path = out / "inputs" / f"{name}{tag}{suffix(seed, args.steps)}.toml"
        source = ROOT / "configs" / f"{name}.toml"
        table = merged(source, over or {}, QUICK["config"] if args.quick else {},
                       step_over(source, args.steps))
        path.write_text(toml_text({**table, "seed": seed}))
        return path

    w = ["--workers", str(args.workers), "--no-progress"]
    stages.run("build strips", "build", recipe("larm_small_strips"), "--out",
               out / "strips", *w)
    variant = "" if args.state_encoding == "token" else f"_{args.state_encoding}"
    encoding = {"model": {"state_encoding": args.state_encoding}}
    if args.memorise:
        tag = suffix(0, args.steps)
        memorised(stages, out, {
            f"memorised_model{variant}{tag}": config("larm_small", 0, "_memorised" + variant,
                                                     {**MEMORISE, **encoding}),
            f"memorised_nostate{tag}": config("larm_small_nostate", 0, "_memorised",
                                              MEMORISE)}, variant + tag, args.together)
        return
    stages.run("build data", "build", recipe("larm_small"), "--out", out / "data", *w)
    real = (args.data_root / "7128" / "mobility.urdf").is_file()
    if real:
        stages.run("build real", "build", recipe("larm_small_real"), "--data-root",
                   args.data_root, "--out", out / "real", *w)
    else:
        print(f"no PartNet-Mobility objects at {args.data_root}: the real set is left out")
    runs, first = [], None
    for seed in args.seeds:
        tag = suffix(seed, args.steps)
        folders = {f"model{variant}{tag}": config("larm_small", seed, variant, encoding),
                   f"nostate{tag}": config("larm_small_nostate", seed)}
        tag = variant + tag
        ckpts = train_and_calibrate(stages, out, folders, out / "data", "train",
                                    args.together)
        runs += [out / f for f in folders]
        test = out / f"test{tag}"    # labels in the tables: the run folders' names
        stages.run(f"test procedural{tag}", "larm", "test", *ckpts, "--build",
                   out / "data", "--split", "test", "--strips", 4, "--strips-build",
                   out / "strips", "--out", test, done=test / "heldout.json")
        if real:
            test = out / f"test_real{tag}"
            stages.run(f"test real{tag}", "larm", "test", *ckpts, "--build",
                       out / "real", "--split", "test", "--out", test,
                       done=test / "heldout.json")
        first = first or ckpts
    tag = variant + suffix(0, args.steps)
    stages.run(f"curves{tag}", "larm", "curves", *runs, "--out", out / f"curves{tag}.png")
    objects, joints = eval_targets(out / "data", args.eval_objects)
    stages.run(f"eval procedural{tag}", "eval", *objects, *[f"--joint={j}" for j in joints],
               "--checkpoint", first[0], "--out", out / f"eval{tag}",
               done=out / f"eval{tag}" / "results.json")
    if real:
        objects, joints = eval_targets(out / "real", args.eval_objects)
        stages.run(f"eval real{tag}", "eval", *[args.data_root / o.name for o in objects],
                   *[f"--joint={j}" for j in joints], "--checkpoint", first[0],
                   "--out", out / f"eval_real{tag}",
                   done=out / f"eval_real{tag}" / "results.json")
    print("\n" + "\n".join(f"{k:18s} {v['seconds']:8.0f} s   {v['command']}"
                           for k, v in stages.record.items()))
    for seed in args.seeds:
        for name in ("test", "test_real"):
            table = out / f"{name}{variant}{suffix(seed, args.steps)}" / "heldout.txt"
            if table.is_file():
                print("\n" + table.read_text())
    if len(args.seeds) > 1:
        for name in ("test", "test_real"):
            text = seed_table(out, name, args.seeds, variant, args.steps)
            if text:
                print("\n" + text)


if __name__ == "__main__":
    main()
