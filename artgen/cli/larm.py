"""`artgen larm train|infer|test`: training LARM on shards, predicting with it, and
scoring it on held-out samples."""
from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path

import numpy as np

from artgen.cli.common import folder, minutes, whole
from artgen.errors import UsageError

INFER_HELP = """Predict views of an object from 6 posed inputs: a build sample (--build,
--key) or a folder with cameras.json (--images). The target is a stored view of the
sample (--view), or a camera on a sphere (--azimuth/--elevation/--distance) at --q.
--sweep N writes q from 0 to 1 at that camera, --orbit N a turn around the object."""


def cmd_train(args) -> int:
    from artgen.larm.config import load_config
    from artgen.larm.train import Trainer
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    config = load_config(args.config, args.build)
    out = Path(args.out or Path("runs") / config.name)
    trainer = Trainer(config, out, init_from=args.init_from, device=args.device)
    if trainer.rank == 0:
        print(f"training {config.name}: {sum(p.numel() for p in trainer.model.parameters()):,} "
              f"parameters on {trainer.device} x{trainer.world}, from step {trainer.step}; "
              f"run folder {out}")
    records = trainer.run(args.steps, progress=not args.no_progress)
    if trainer.rank == 0 and records:
        last = records[-1]
        print(f"step {last['step']}: loss {last['loss']:.4f}, target PSNR "
              f"{last['psnr']:.2f} dB; checkpoints in {out / 'checkpoints'}")
    return 0


def cmd_infer(args) -> int:
    from artgen.cameras import orbit_camera
    from artgen.larm.infer import (
        Predictor,
        inputs_from_build,
        inputs_from_folder,
        orbit,
        view_distance,
        write_animation,
        write_prediction,
    )
    from artgen.metrics import psnr
    if bool(args.build) == bool(args.images):
        raise UsageError("give either --build and --key, or --images")
    if args.build and not args.key:
        raise UsageError("--build needs --key (a sample key from index.jsonl)")
    predictor = Predictor(args.checkpoint, args.device)
    inputs = (inputs_from_build(args.build, args.key, size=args.size) if args.build
              else inputs_from_folder(args.images, args.size))
    out = Path(args.out)
    q = args.q
    if args.view is not None:
        if inputs.sample is None:
            raise UsageError("--view needs --build (a stored view of the sample)")
        if args.view >= len(inputs.sample["cameras"]):
            raise UsageError(f"--view {args.view}: the sample has views 0.."
                             f"{len(inputs.sample['cameras']) - 1}")
        camera = inputs.sample["cameras"][args.view]
        q = float(inputs.sample["q"][args.view]) if q is None else q
    else:
        distance, fov = view_distance(inputs)
        h, w = inputs.size
        camera = orbit_camera(args.azimuth, args.elevation, args.distance or distance,
                              fov, w, h)
    q = 0.5 if q is None else q
    item = predictor(inputs, [camera], [q])[0]
    write_prediction(item, out)
    print(f"{inputs.name}: prediction at q={q:.2f} in {out} (preview.png)")
    if args.view is not None and abs(q - float(inputs.sample["q"][args.view])) < 1e-6:
        truth = inputs.sample["rgb"][args.view].permute(1, 2, 0).numpy()
        print(f"PSNR against the stored view {args.view}: {psnr(item['rgb'], truth):.2f} dB")
    if args.sweep:
        states = list(np.linspace(0, 1, args.sweep))
        gif = write_animation(predictor(inputs, [camera] * len(states), states), out, "sweep")
        print(f"state sweep q=0..1 ({args.sweep} frames): {gif}")
    if args.orbit:
        cams = orbit(inputs, args.orbit, args.elevation)
        gif = write_animation(predictor(inputs, cams, [q] * len(cams)), out, "orbit")
        print(f"orbit at q={q:.2f} ({args.orbit} frames): {gif}")
    (out / "infer.json").write_text(json.dumps({
        "checkpoint": str(args.checkpoint), "inputs": inputs.name, "q": q,
        "camera": camera.record(), "step": predictor.state["step"]}, indent=2) + "\n")
    return 0


TEST_HELP = """Score checkpoints on a build's held-out split: every view that is not one
of the 6 inputs (3 at q=0, 3 at q=1) is a target, reported in two groups: at an input
state (q = 0 or 1, a novel view) and at an intermediate state (a novel view and state).
PSNR of RGB (over the image, and over the true part's pixels: part_psnr) and SSIM,
depth error (mean |pred - true| inside the true foreground),
foreground and part IoU, for each checkpoint and for the nearest input view (the input
whose camera is nearest the target's, at the nearer input state). On a paired build
(--strips-build, or --strips on the build itself), the state response too: how much
each model's RGB changes from q=0 to q=1 at one camera where the object does, against
the truth's change, and each model's RGB PSNR split by region (where the part sweeps,
the rest of the object, the background) at the input states and between them. Under
the table: each checkpoint minus every later source, ± a standard error clustered by
object. Writes heldout.json and heldout.txt to --out, and with --strips N
pictures of N paired samples."""


CALIBRATE_HELP = """Fit the foreground and part thresholds of a checkpoint: its masks are
its probabilities above them (0.5 until calibrated). The part head's balanced BCE
inflates small parts' probabilities, so 0.5 is rarely right. Every non-input view of
the first N samples of the split (train: the held-out split stays held out) is
predicted; the threshold with the best mean IoU is chosen from 0.05 to 0.95 and stored
in the checkpoint, which `larm test`, `larm infer` and `artgen eval --checkpoint` then
use."""


def _label(path: str, taken: set) -> str:
    """A checkpoint's or run's label: its run folder's name (…/RUN/checkpoints/x.pt, or
    RUN itself), with -2, -3 … where two runs share a name."""
    p = Path(path)
    name = (p.name if p.is_dir() else
            p.parent.parent.name if p.parent.name == "checkpoints" else p.stem)
    label, k = name, 2
    while label in taken:
        label, k = f"{name}-{k}", k + 1
    return label


def cmd_test(args) -> int:
    from PIL import Image

    from artgen.files import write_bytes, write_json
    from artgen.scoring.counterfactual import format_counterfactual
    from artgen.scoring.heldout import score_models, format_paired, format_table
    from artgen.scoring.measures import paired_scores
    from artgen.scoring.paired import paired_keys
    from artgen.scoring.regions import format_regions
    from artgen.scoring.response import format_response
    from artgen.scoring.strips import strip
    from artgen.larm.infer import Predictor
    models: dict = {}
    for path in args.checkpoints:
        models[_label(path, set(models))] = Predictor(path, args.device)
    result = score_models(models, args.build, args.split, args.samples, args.seed,
                          grid=tuple(np.linspace(0.0, 1.0, args.grid).round(6)),
                          counterfactual_targets=args.grid_targets,
                          targets_per_sample=args.targets, max_minutes=args.max_minutes,
                          progress=not args.no_progress)
    if result["stopped"]:
        print(f"stopped: {result['stopped']}; the table scores those")
    result["checkpoints"] = {label: {"path": str(path), "step": p.state["step"],
                                     "thresholds": p.thresholds}
                             for (label, p), path in zip(models.items(), args.checkpoints)}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    table = "\n\n".join(filter(None, [
        format_table(result), format_paired(result),
        format_counterfactual(result["counterfactual"]) if models else ""]))
    paired = args.strips_build or args.build
    keys = paired_keys(paired, args.split) if args.strips or args.strips_build else []
    if (args.strips or args.strips_build) and not keys:
        raise UsageError(f"{paired}: no paired sample in split '{args.split}' for strips "
                         "and state response (a paired plan with q = 0 and 1)")
    if keys and models:
        result.update(paired_scores(models, paired, keys, seed=args.seed))
        table += "\n\n" + format_response(result["state_response"])
        table += "\n\n" + format_regions(result["regions"])
    print(table)
    write_json(out / "heldout.json", result)
    write_bytes(out / "heldout.txt", (table + "\n").encode())
    if args.strips:
        for key in keys[:args.strips]:
            picture = strip(models, paired, key, seed=args.seed)
            path = out / "strips" / f"{key}.png"
            path.parent.mkdir(parents=True, exist_ok=True)
            Image.fromarray(picture).save(path)
        print(f"{len(keys[:args.strips])} strips in {out / 'strips'}")
    print(f"table in {out / 'heldout.txt'}, numbers in {out / 'heldout.json'}")
    return 0


CONVERT_HELP = """Convert LARM's released checkpoint (model_198000.pth: the state dict of
github sylviayuan-sy/LARM's model, with or without 'module.' and the xyz branch) into an
artgen checkpoint that `larm infer`, `larm test`, `artgen eval --checkpoint` and `larm
train --init-from` take. The file is read as data (tensors only, no pickled code); its
SHA-256 is recorded in the new checkpoint's provenance, and the xyz branch (unused by
artgen) is kept aside in it. With --to larm, the way back: an artgen checkpoint of
LARM's shape (converted, or fine-tuned from one) as the state dict LARM's own
inference.py loads strict, the xyz branch from --like, else the one kept aside, else
made as LARM initialises it (and said)."""


def cmd_convert(args) -> int:
    if args.to == "larm":
        from artgen.larm.official import to_larm
        record = to_larm(args.source, args.out, args.like, args.overwrite)
        print(f"{args.out}: LARM's state dict ({record['tensors']} tensors, step "
              f"{record['step']}), with {record['xyz']}; LARM's inference/inference.py "
              "loads it")
        return 0
    if args.like:
        raise UsageError("--like names the official file whose xyz branch goes back: "
                         "only with --to larm")
    from artgen.larm.official import convert
    record = convert(args.source, args.out, args.size, args.overwrite)
    print(f"{args.out}: LARM {record['tensors']} tensors converted "
          f"({len(record['dropped'])} of the xyz branch kept aside), sha256 "
          f"{record['sha256'][:16]}...; config: configs/larm_official.toml at {args.size} px")
    return 0


def cmd_calibrate(args) -> int:
    from artgen.scoring.calibrate import fit_thresholds, format_fit, store_thresholds
    from artgen.larm.infer import Predictor
    fitted = fit_thresholds(Predictor(args.checkpoint, args.device), args.build,
                            args.split, args.samples, args.seed)
    print(format_fit(fitted))
    print(f"thresholds stored in {store_thresholds(args.checkpoint, fitted, args.out)}")
    return 0


def cmd_curves(args) -> int:
    from artgen.scoring.curves import plot_curves
    runs: dict = {}
    for run in args.runs:
        if not (Path(run) / "metrics.jsonl").is_file():
            raise UsageError(f"{run}: no metrics.jsonl (not a training run folder?)")
        runs[_label(run, set(runs))] = run
    print(f"curves of {len(runs)} runs in {plot_curves(runs, args.out)}")
    return 0


def add_parsers(sub) -> None:
    larm = sub.add_parser("larm", help="train the LARM model on shards, predict with it")
    lsub = larm.add_subparsers(dest="larm_command", metavar="COMMAND", required=True)
    p = lsub.add_parser("train", help="train (or resume) a run from a config (configs/*.toml)")
    p.add_argument("config")
    p.add_argument("--build", help="the build folder (overrides data.build)")
    p.add_argument("--out", type=folder, help="run folder (default runs/NAME); resumed when it has "
                   "checkpoints")
    p.add_argument("--init-from", metavar="CKPT", help="start from another stage's "
                   "checkpoint (grows RGB-only heads and q-less tokenizers)")
    p.add_argument("--steps", type=whole(1), help="stop at this step, 1 or more (default "
                   "optim.steps)")
    p.add_argument("--device", help="cpu, cuda, cuda:1 (default: cuda when there is one)")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=cmd_train)

    p = lsub.add_parser("infer", help="predict views from posed inputs", description=INFER_HELP,
                        formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("checkpoint")
    p.add_argument("--build", help="a build folder")
    p.add_argument("--key", help="a sample of the build")
    p.add_argument("--images", help="a folder with cameras.json and the images it lists")
    p.add_argument("--size", type=whole(8, 16384), help="resize inputs to SIZE x SIZE "
                   "(8..16384)")
    p.add_argument("--view", type=whole(0), help="target: this stored view's camera (and "
                   "q); 0 .. the sample's views - 1")
    p.add_argument("--azimuth", type=float, default=30.0, help="degrees from the front")
    p.add_argument("--elevation", type=float, default=20.0)
    p.add_argument("--distance", type=float, help="default: the inputs' mean distance")
    p.add_argument("--q", type=float, help="joint state in [0, 1] (default 0.5, or the "
                   "stored view's)")
    p.add_argument("--sweep", type=whole(0, 10_000), default=0, metavar="N",
                   help="q sweep frames + GIF (0 = none; up to 10000)")
    p.add_argument("--orbit", type=whole(0, 10_000), default=0, metavar="N",
                   help="orbit frames + GIF (0 = none; up to 10000)")
    p.add_argument("--device")
    p.add_argument("--out", type=folder, required=True)
    p.set_defaults(func=cmd_infer)

    p = lsub.add_parser("test", help="held-out table: checkpoints against the nearest input",
                        description=TEST_HELP,
                        formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("checkpoints", nargs="*", metavar="CKPT",
                   help="checkpoints to score (none: only the baseline)")
    p.add_argument("--build", required=True, help="a build folder")
    p.add_argument("--split", default="test", help="split to score (default test)")
    p.add_argument("--samples", type=whole(1), help="only the first N samples of the split "
                   "(1 or more)")
    p.add_argument("--seed", type=whole(0, 2**63 - 1), default=0,
                   help="draws the inputs (default 0)")
    p.add_argument("--grid", type=whole(2, 101), default=11, metavar="N",
                   help="q grid of the counterfactual state test: N values over [0, 1] "
                   "(default 11)")
    p.add_argument("--grid-targets", type=whole(1), metavar="N",
                   help="counterfactual test on N intermediate targets per sample, spread "
                   "over its views (default: all; each costs a prediction per grid q)")
    p.add_argument("--targets", type=whole(1), metavar="N",
                   help="score N targets per sample, spread over its views (default all; "
                   "recorded in heldout.json): a released-size model on a CPU takes "
                   "minutes per target")
    p.add_argument("--max-minutes", type=minutes, metavar="M",
                   help="stop before a prediction that would start after M minutes; the "
                   "table scores the samples finished whole (recorded as 'stopped')")
    p.add_argument("--no-progress", action="store_true",
                   help="no progress bar (predictions made, time left)")
    p.add_argument("--strips", type=whole(0, 1000), default=0, metavar="N",
                   help="pictures of N paired samples: inputs, predictions at q = 0, "
                   "0.25, 0.5, 0.75, 1 and the truth")
    p.add_argument("--strips-build", help="a paired build for the strips and the state "
                   "response (default: --build)")
    p.add_argument("--device")
    p.add_argument("--out", type=folder, required=True)
    p.set_defaults(func=cmd_test)

    p = lsub.add_parser("convert", help="an artgen checkpoint from LARM's released one "
                        "(or, --to larm, back)", description=CONVERT_HELP)
    p.add_argument("source", help="the official .pth (e.g. weight/larm/model_198000.pth); "
                   "with --to larm, an artgen checkpoint")
    p.add_argument("--out", required=True, help="the file to write")
    p.add_argument("--to", choices=["artgen", "larm"], default="artgen",
                   help="artgen (default): an artgen checkpoint of an official file; larm: "
                   "the official state dict of an artgen checkpoint of LARM's shape")
    p.add_argument("--like", help="with --to larm: the official file whose xyz branch is "
                   "put back (default: the one the checkpoint was converted from, else one "
                   "made as LARM initialises it)")
    p.add_argument("--size", type=whole(8, 8192), default=512,
                   help="image size the checkpoint's users resize to (default 512, as it "
                   "was trained)")
    p.add_argument("--overwrite", action="store_true", help="replace --out if it exists")
    p.set_defaults(func=cmd_convert)

    p = lsub.add_parser("calibrate", help="fit a checkpoint's mask thresholds on training "
                        "samples and store them in it", description=CALIBRATE_HELP)
    p.add_argument("checkpoint")
    p.add_argument("--build", required=True, help="a build folder")
    p.add_argument("--split", default="train", help="split to fit on (default train)")
    p.add_argument("--samples", type=whole(1), default=8,
                   help="its first N samples (1 or more; default 8)")
    p.add_argument("--seed", type=whole(0, 2**63 - 1), default=0,
                   help="draws the inputs (default 0)")
    p.add_argument("--out", help="write the calibrated checkpoint here (default: in place)")
    p.add_argument("--device")
    p.set_defaults(func=cmd_calibrate)

    p = lsub.add_parser("curves", help="training curves of runs as a PNG (loss, train and "
                        "held-out PSNR against step)")
    p.add_argument("runs", nargs="+", metavar="RUN", help="training run folders")
    p.add_argument("--out", required=True, help="the PNG to write")
    p.set_defaults(func=cmd_curves)
