"""`artgen larm train|infer`: the model's commands (registered by artgen.cli)."""
from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path

import numpy as np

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
    from artgen.larm.infer import (Predictor, inputs_from_build, inputs_from_folder, orbit,
                                   view_distance, write_animation, write_prediction)
    from artgen.larm.losses import psnr
    if bool(args.build) == bool(args.images):
        raise ValueError("give either --build and --key, or --images")
    if args.build and not args.key:
        raise ValueError("--build needs --key (a sample key from index.jsonl)")
    predictor = Predictor(args.checkpoint, args.device)
    inputs = (inputs_from_build(args.build, args.key, size=args.size) if args.build
              else inputs_from_folder(args.images, args.size))
    out = Path(args.out)
    q = args.q
    if args.view is not None:
        if inputs.sample is None:
            raise ValueError("--view needs --build (a stored view of the sample)")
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
        import torch
        truth = inputs.sample["rgb"][args.view].permute(1, 2, 0).numpy()
        value = psnr(torch.from_numpy(item["rgb"]).float()[None, None] / 255,
                     torch.from_numpy(truth).float()[None, None] / 255)
        print(f"PSNR against the stored view {args.view}: {float(value):.2f} dB")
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


EVAL_HELP = """Reconstruct articulated assets (joint, body and part meshes, URDF) and score
them with the paper's metrics. The view source is artgen's own renders of the ground
truth (the oracle; default) or a LARM checkpoint (--checkpoint), whose 6 inputs are
ground-truth renders at q=0 and q=1. Prints the table (per category, then the
average) and writes OUT/results.json and OUT/<object>_<joint>/asset/."""


def model_source(predictor, variant, renderer, seed: int = 0,
                 open_seed: int | None = None):
    """A checkpoint's (`predictor`'s) view source for `variant`: 3 ground-truth views at
    q=0 (cameras from `seed`: shared by the parts of a multi-part object) and 3 at q=1
    (cameras from `open_seed`, default `seed`)."""
    import torch

    from artgen.larm.evaluate import random_cameras
    from artgen.larm.infer import Inputs
    from artgen.larm.sources import ModelSource, OracleSource
    size = predictor.state["config"]["data"]["size"]
    cams = (random_cameras(np.random.default_rng(seed), 3, size)
            + random_cameras(np.random.default_rng(seed if open_seed is None else open_seed),
                             3, size))
    qs = [0.0] * 3 + [1.0] * 3
    obs = OracleSource(variant, renderer).observe(cams, qs)
    rgb = torch.from_numpy(np.stack([o.rgb for o in obs])).permute(0, 3, 1, 2).contiguous()
    return ModelSource(predictor, Inputs(rgb, cams, qs, variant.key)), size


def _report(row: dict) -> None:
    for part in row["parts"]:
        e = part["joint_errors"]
        print(f"{row['object']} {part['joint']}: axis {np.degrees(e['axis_angle']):.2f} deg, "
              f"origin {e.get('axis_origin', float('nan')):.4f}", flush=True)
        if "warning" in part["estimate"]["details"]:
            print(f"  warning: {part['estimate']['details']['warning']}")
    print(f"{row['object']} {row['joint']}: CD {row['chamfer_all']:.4f}, F "
          f"{row['fscore_all']:.3f}; reconstruction {row['seconds']['total']:.1f}s", flush=True)


def cmd_eval(args) -> int:
    from artgen.cli import _load
    from artgen.larm.evaluate import (EvalConfig, evaluate_parts, format_table,
                                      shared_variants, summary, variants_of)
    from artgen.larm.meshes import FusionConfig
    from artgen.larm.sources import OracleSource
    from artgen.render.pyrender_backend import PyrenderRenderer
    out = Path(args.out)
    lpips = None
    if args.lpips_backbone or args.lpips_linear:
        if not (args.lpips_backbone and args.lpips_linear):
            raise ValueError("LPIPS needs both --lpips-backbone and --lpips-linear")
        from artgen.larm.lpips import LPIPS
        lpips = LPIPS(args.lpips_backbone, args.lpips_linear)
    clip = None
    if args.clip:
        from artgen.larm.clip import CLIPSimilarity
        clip = CLIPSimilarity(args.clip)
    predictor = None
    if args.checkpoint:              # loaded once for every object and part
        from artgen.larm.infer import Predictor
        predictor = Predictor(args.checkpoint)
    renderer = PyrenderRenderer()
    rows = []
    for path in args.objects:
        obj = _load(path)
        if args.multi:         # one reconstruction of every target joint together
            groups = [shared_variants(obj, args.joint)]
        else:
            groups = [[v] for v in variants_of(obj, args.joint)]
        for variants in groups:
            size, sources = args.size, []
            for k, variant in enumerate(variants):
                if predictor:            # 3 shared closed views + 3 of this part open
                    source, size = model_source(predictor, variant, renderer, args.seed,
                                                open_seed=args.seed + 1 + k)
                else:
                    source = OracleSource(variant, renderer)
                sources.append(source)
            config = EvalConfig(states=args.states, matcher=args.matcher, points=args.points,
                                size=size, seed=args.seed, fusion=FusionConfig(size=size))
            name = variants[0].key if len(variants) == 1 else f"{variants[0].object.name}_multi"
            row = evaluate_parts(variants, sources, out / name, config, renderer,
                                 lpips=lpips, clip=clip)
            rows.append(row)
            _report(row)
    renderer.close()
    if not rows:
        raise ValueError("no limited revolute or prismatic joint to evaluate")
    table = summary(rows)
    print(format_table(table))
    metrics = {"lpips": lpips.name if lpips else "not computed: no LPIPS weights given",
               "clip": clip.name if clip else "not computed: no CLIP model given"}
    for name, what in metrics.items():
        print(f"{name}: {what}")
    source = f"checkpoint {args.checkpoint}" if args.checkpoint else "oracle"
    (out / "results.json").write_text(json.dumps(
        {"source": source, **metrics, "rows": rows, "table": table}, indent=2,
        default=float) + "\n")
    print(f"wrote {out / 'results.json'} ({source})")
    return 0


def add_parsers(sub) -> None:
    p = sub.add_parser("eval", help="reconstruct assets and score them (paper metrics)",
                       description=EVAL_HELP,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("objects", nargs="+", help="object folders or spec .toml files")
    p.add_argument("--joint", action="append", help="only this joint (repeatable)")
    p.add_argument("--checkpoint", help="a LARM checkpoint as the view source")
    p.add_argument("--multi", action="store_true", help="reconstruct every target joint "
                   "of an object together (3K+3 inputs with a checkpoint; the body fused "
                   "with all movable parts removed)")
    p.add_argument("--states", type=int, default=5, help="joint states queried (paper: 5)")
    p.add_argument("--matcher", default="flow", choices=["flow", "sift"])
    p.add_argument("--points", type=int, default=100_000, help="points per mesh")
    p.add_argument("--size", type=int, default=256, help="view size (oracle source)")
    p.add_argument("--lpips-backbone", metavar="PTH", help="torchvision vgg16 weights "
                   "(LPIPS and temporal LPIPS are computed only with both files)")
    p.add_argument("--lpips-linear", metavar="PTH", help="the lpips package's "
                   "weights/v0.1/vgg.pth")
    p.add_argument("--clip", metavar="DIR", help="a local Hugging Face CLIP model folder "
                   "(appearance CLIP similarity)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", required=True)
    p.set_defaults(func=cmd_eval)

    larm = sub.add_parser("larm", help="train the LARM model on shards, predict with it")
    lsub = larm.add_subparsers(dest="larm_command", metavar="COMMAND", required=True)
    p = lsub.add_parser("train", help="train (or resume) a run from a config (configs/*.toml)")
    p.add_argument("config")
    p.add_argument("--build", help="the build folder (overrides data.build)")
    p.add_argument("--out", help="run folder (default runs/NAME); resumed when it has "
                   "checkpoints")
    p.add_argument("--init-from", metavar="CKPT", help="start from another stage's "
                   "checkpoint (grows RGB-only heads and q-less tokenizers)")
    p.add_argument("--steps", type=int, help="stop at this step (default optim.steps)")
    p.add_argument("--device", help="cpu, cuda, cuda:1 (default: cuda when there is one)")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=cmd_train)

    p = lsub.add_parser("infer", help="predict views from posed inputs", description=INFER_HELP,
                        formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("checkpoint")
    p.add_argument("--build", help="a build folder")
    p.add_argument("--key", help="a sample of the build")
    p.add_argument("--images", help="a folder with cameras.json and the images it lists")
    p.add_argument("--size", type=int, help="resize inputs to SIZE x SIZE")
    p.add_argument("--view", type=int, help="target: this stored view's camera (and q)")
    p.add_argument("--azimuth", type=float, default=30.0, help="degrees from the front")
    p.add_argument("--elevation", type=float, default=20.0)
    p.add_argument("--distance", type=float, help="default: the inputs' mean distance")
    p.add_argument("--q", type=float, help="joint state in [0, 1] (default 0.5, or the "
                   "stored view's)")
    p.add_argument("--sweep", type=int, default=0, metavar="N", help="q sweep frames + GIF")
    p.add_argument("--orbit", type=int, default=0, metavar="N", help="orbit frames + GIF")
    p.add_argument("--device")
    p.add_argument("--out", required=True)
    p.set_defaults(func=cmd_infer)
