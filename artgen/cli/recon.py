"""`artgen eval`: reconstruct articulated assets and score them (the paper's metrics)."""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from artgen.cli.common import folder, whole
from artgen.errors import UsageError

EVAL_HELP = """Reconstruct articulated assets (joint, body and part meshes, URDF) and score
them with the paper's metrics. The view source is artgen's own renders of the ground
truth (the oracle; default) or a LARM checkpoint (--checkpoint), whose 6 inputs are
ground-truth renders at q=0 and q=1. Prints the table (per category, then the
average) and writes OUT/results.json and OUT/<object>_<joint>/asset/. A capture folder
(`artgen capture`) is reconstructed from its own 6 inputs by the checkpoint, the joint's
type as the views show it; it has no truth, so it is reconstructed, not scored
(OUT/<capture>/asset/, its joint in results.json's "captures")."""


def _report(row: dict) -> None:
    for part in row["parts"]:
        e, t = part["joint_errors"], part["type"]
        kind = t["estimated"] + ("" if t["estimated"] == t["true"] else
                                 f" (WRONG: it is {t['true']})")
        print(f"{row['object']} {part['joint']}: {kind}, axis "
              f"{np.degrees(e['axis_angle']):.2f} deg, origin "
              f"{e.get('axis_origin', float('nan')):.4f}", flush=True)
        if "warning" in part["estimate"]["details"]:
            print(f"  warning: {part['estimate']['details']['warning']}")
    print(f"{row['object']} {row['joint']}: CD {row['chamfer_all']:.4f}, F "
          f"{row['fscore_all']:.3f}; reconstruction {row['seconds']['total']:.1f}s", flush=True)


def joints_of(obj, selectors: list[str] | None) -> list[str] | None:
    """The joints `--joint` picks on `obj`: a plain NAME names a joint of every object,
    OBJECT:NAME one of the object so named; None (all target joints) when no selector
    names this object's joints."""
    names = []
    for s in selectors or []:
        target, _, joint = s.rpartition(":")
        if not joint or (target and ":" in target):
            raise UsageError(f"--joint '{s}': expected NAME or OBJECT:NAME")
        if not target or target == obj.name:
            names.append(joint)
    return names or None


def cmd_eval(args) -> int:
    from artgen.assets import load
    from artgen.recon.evaluate import (
        EvalConfig,
        evaluate_parts,
        format_table,
        shared_variants,
        summary,
        variants_of,
    )
    from artgen.recon.fusion import FusionConfig
    from artgen.recon.sources import OracleSource, model_source
    from artgen.render import get_renderer
    out = Path(args.out)
    lpips = None
    if args.lpips_backbone or args.lpips_linear:
        if not (args.lpips_backbone and args.lpips_linear):
            raise UsageError("LPIPS needs both --lpips-backbone and --lpips-linear")
        from artgen.recon.lpips import LPIPS
        lpips = LPIPS(args.lpips_backbone, args.lpips_linear)
    clip = None
    if args.clip:
        from artgen.recon.clip import CLIPSimilarity
        clip = CLIPSimilarity(args.clip)
    predictor = None
    if args.checkpoint:              # loaded once for every object and part
        from artgen.larm.infer import Predictor
        predictor = Predictor(args.checkpoint)
    renderer = get_renderer("pyrender")
    rows, captures = [], []
    for path in args.objects:
        if is_capture(Path(path)):
            captures.append(_reconstruct_capture(Path(path), predictor, out, args))
            continue
        obj = load(path)
        joints = joints_of(obj, args.joint)
        if args.multi:         # one reconstruction of every target joint together
            groups = [shared_variants(obj, joints)]
        else:
            groups = [[v] for v in variants_of(obj, joints)]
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
                                size=size, seed=args.seed, joint_type=args.joint_type,
                                fusion=FusionConfig(size=size))
            name = variants[0].key if len(variants) == 1 else f"{variants[0].object.name}_multi"
            row = evaluate_parts(variants, sources, out / name, config, renderer,
                                 lpips=lpips, clip=clip)
            rows.append(row)
            _report(row)
    renderer.close()
    if not rows and not captures:
        raise UsageError("no limited revolute or prismatic joint to evaluate")
    table = summary(rows) if rows else {}
    if rows:
        print(format_table(table))
    metrics = {"lpips": lpips.name if lpips else "not computed: no LPIPS weights given",
               "clip": clip.name if clip else "not computed: no CLIP model given"}
    for name, what in metrics.items():
        print(f"{name}: {what}")
    source = f"checkpoint {args.checkpoint}" if args.checkpoint else "oracle"
    (out / "results.json").write_text(json.dumps(
        {"source": source, **metrics, "rows": rows, "table": table, "captures": captures},
        indent=2,
        default=float) + "\n")
    print(f"wrote {out / 'results.json'} ({source})")
    return 0


def is_capture(path: Path) -> bool:
    from artgen.capture.scene import is_capture
    return path.is_dir() and is_capture(path)


def _reconstruct_capture(folder: Path, predictor, out: Path, args) -> dict:
    """A capture's joint, meshes and URDF from the checkpoint's views of its inputs."""
    from artgen.larm.infer import inputs_from_folder
    from artgen.recon.evaluate import EvalConfig, reconstruct
    from artgen.recon.fusion import FusionConfig
    from artgen.recon.sources import ModelSource
    if predictor is None:
        raise UsageError(f"{folder}: a capture is reconstructed from a checkpoint's views: "
                         "give --checkpoint")
    size = predictor.state["config"]["data"]["size"]
    source = ModelSource(predictor, inputs_from_folder(folder, size))
    config = EvalConfig(states=args.states, matcher=args.matcher, points=args.points,
                        size=size, seed=args.seed, fusion=FusionConfig(size=size))
    made = reconstruct([source], out / folder.name, folder.name, "capture", config)
    est = made.estimates[0]
    print(f"{folder.name}: {est.type} joint, axis {np.round(est.axis, 3).tolist()}, origin "
          f"{np.round(est.origin, 3).tolist()} (object frame; not scored: a capture has no "
          f"truth); asset {out / folder.name / 'asset'}; {made.seconds['total']:.1f}s",
          flush=True)
    if "warning" in est.details:
        print(f"  warning: {est.details['warning']}")
    return {"capture": str(folder), "estimate": est.record(), "seconds": made.seconds,
            "asset": str(out / folder.name / "asset")}


def add_parsers(sub) -> None:
    p = sub.add_parser("eval", help="reconstruct assets and score them (paper metrics)",
                       description=EVAL_HELP,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("objects", nargs="+", help="object folders, spec .toml files or capture "
                   "folders (with --checkpoint)")
    p.add_argument("--joint", action="append", metavar="[OBJECT:]NAME",
                   help="only this joint, of every object or of OBJECT (its name, as "
                   "results.json writes it); repeatable; default: every target joint")
    p.add_argument("--checkpoint", help="a LARM checkpoint as the view source")
    p.add_argument("--multi", action="store_true", help="reconstruct every target joint "
                   "of an object together (3K+3 inputs with a checkpoint; the body fused "
                   "with all movable parts removed)")
    p.add_argument("--states", type=whole(2, 64), default=5,
                   help="joint states queried (2..64; paper: 5)")
    p.add_argument("--matcher", default="flow", choices=["flow", "sift"])
    p.add_argument("--joint-type", default="auto", choices=["auto", "given"],
                   help="auto: revolute or prismatic as the views show it (type accuracy "
                   "is reported); given: the true type, as the paper assumes")
    p.add_argument("--points", type=whole(100, 10_000_000), default=100_000,
                   help="points per mesh (100..10000000)")
    p.add_argument("--size", type=whole(32, 4096), default=256,
                   help="view size, oracle source (32..4096)")
    p.add_argument("--lpips-backbone", metavar="PTH", help="torchvision vgg16 weights "
                   "(LPIPS and temporal LPIPS are computed only with both files)")
    p.add_argument("--lpips-linear", metavar="PTH", help="the lpips package's "
                   "weights/v0.1/vgg.pth")
    p.add_argument("--clip", metavar="DIR", help="a local Hugging Face CLIP model folder "
                   "(appearance CLIP similarity)")
    p.add_argument("--seed", type=whole(0, 2**63 - 1), default=0)
    p.add_argument("--out", type=folder, required=True)
    p.set_defaults(func=cmd_eval)
