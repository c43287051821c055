"""Commands over finished builds: `artgen shards verify|stats`, `artgen qa`,
`artgen export`."""
from __future__ import annotations

import json

from artgen.cli.common import folder, print_table, whole, writing
from artgen.errors import UsageError


def cmd_shards_verify(args) -> int:
    from artgen.shards.verify import verify
    report = verify(args.folder)
    for line in report.problems:
        print(line)
    read = f" ({report.bytes_read / 1e6:.1f} MB read from {args.folder})" \
        if report.bytes_read else ""
    print(f"{report.shards} shards, {report.samples} samples checked{read}: "
          + ("ok" if report.ok else f"{len(report.problems)} problems"))
    return 0 if report.ok else 1


def cmd_shards_stats(args) -> int:
    from artgen.shards.stats import stats
    info = stats(args.folder, args.samples)
    if args.json:
        print(json.dumps(info, indent=1))
        return 0
    print(f"{info['samples']} samples, {info['views']} views, {info['shards']} shards, "
          f"{info['bytes'] / 1e6:.1f} MB ({info['bytes_per_sample'] / 1e6:.2f} MB/sample)"
          + ("" if info["complete"] else "; the build is not complete"))
    rows = [{"split": k, "samples": v["samples"], "views": v["views"],
             "objects": v["objects"],
             "categories": ", ".join(f"{c} {n}" for c, n in sorted(v["categories"].items()))}
            for k, v in info["splits"].items()]
    if rows:
        print_table(rows, [("split", "split"), ("samples", "samples"), ("views", "views"),
                           ("objects", "objects"), ("categories", "categories (objects)")])
        figures = [{"split": k, "read": v["samples_read"],
                    "joints": ", ".join(f"{t} {n}" for t, n in v["joint_types"].items()),
                    "q": " ".join(map(str, v["q_histogram"])),
                    "rgb": " ".join(f"{m:.3f}±{s:.3f}" for m, s in zip(v["rgb_mean"],
                                                                      v["rgb_std"])),
                    "depth": "-" if v["depth_range"] is None else
                    f"{v['depth_range'][0]:.3f}-{v['depth_range'][1]:.3f}"}
                   for k, v in info["splits"].items()]
        print_table(figures, [("split", "split"), ("read", "samples read"),
                              ("joints", "joint types"), ("q", "views per q tenth"),
                              ("rgb", "RGB mean±std"), ("depth", "depth range")])
    if info["failures"]:
        print("failures by stage: " + ", ".join(f"{k} {v}" for k, v in
                                                info["failures"].items()))
    return 0


def cmd_export(args) -> int:
    from artgen.shards.export import export
    from artgen.shards.export import LARM_HEIGHT
    if args.resolution is not None and args.format != "larm":
        raise UsageError(f"--resolution is for --format larm (the LARM config's "
                         f"resolution); {args.format} exports keep the stored size")
    resolution = LARM_HEIGHT if args.resolution is None else args.resolution
    with writing(args.out):
        result = export(args.folder, args.format, args.out, args.split, args.overwrite,
                        resolution)
    print(f"exported {result['samples']} samples as {result['folders']} {result['format']} "
          f"folders to {args.out}; list file {result['list']}")
    return 0


def cmd_qa(args) -> int:
    """Check renders against labels and metadata; exit 1 when a check fails."""
    from artgen.qa.run import run_qa
    from artgen.shards.folder import open_build
    qa_dir = open_build(args.folder).qa_dir       # a URL build's: in its local copy
    with writing(qa_dir):
        report = run_qa(args.folder, args.sample, args.seed, progress=not args.no_progress)
    rows = [{"check": name, "passed": s["passed"], "failed": s["failed"],
             "worst": f"{s['worst']:.4g}", "tolerance": f"{s['tolerance']:.4g}"}
            for name, s in report["summary"].items()]
    print_table(rows, [("check", "check"), ("passed", "passed"), ("failed", "failed"),
                       ("worst", "worst value"), ("tolerance", "tolerance")])
    from artgen.qa.report import view_command
    failing = report["failing_samples"]
    for key in failing[:10]:
        bad = [r for r in report["samples"][key] if not r["passed"]]
        print(f"FAIL {key}: " + "; ".join(f"{r['check']} {r['value']:.4g} ({r['detail']})"
                                           for r in bad))
        print(f"  in 3D: {view_command(args.folder, key)}")
    print(f"{report['samples_checked']} samples checked, {len(failing)} failing; report in "
          f"{qa_dir / 'report.json'}")
    return 1 if failing else 0


def add_parsers(sub) -> None:
    shards = sub.add_parser("shards", help="check and summarise a finished build")
    ssub = shards.add_subparsers(dest="shards_command", metavar="ACTION", required=True)
    p = ssub.add_parser("verify", help="check every shard against the index (exit 1 on "
                        "problems)")
    p.add_argument("folder", help="a build folder or its storage URL")
    p.set_defaults(func=cmd_shards_verify)
    p = ssub.add_parser("stats", help="per split: samples, objects, categories, joint "
                        "types, q histogram, RGB mean/std, depth range; failures")
    p.add_argument("folder", help="a build folder or its storage URL")
    p.add_argument("--samples", type=whole(1), metavar="N", help="decode at most N samples per "
                   "split for the image figures (>= 1; default: every sample)")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_shards_stats)

    p = sub.add_parser("qa", help="check that renders, labels and metadata agree")
    p.add_argument("folder", help="a build folder or its storage URL")
    p.add_argument("--sample", type=whole(1), metavar="N",
                   help="check a seeded subset of N samples (1 or more)")
    p.add_argument("--seed", type=whole(0, 2**63 - 1), default=0)
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=cmd_qa)

    p = sub.add_parser("export", help="write a build in the layout other code reads")
    p.add_argument("folder", help="a build folder or its storage URL")
    p.add_argument("--format", required=True, choices=["larm", "lvsm"])
    p.add_argument("--out", type=folder, required=True)
    p.add_argument("--split", help="only this split (default: all)")
    p.add_argument("--overwrite", action="store_true", help="export into a non-empty "
                   "--out, replacing only the folders and list file this export writes")
    p.add_argument("--resolution", type=whole(1, 16384), metavar="PIXELS",
                   help="larm: the `resolution` of the LARM config that reads the export "
                   "(image height, 1..16384; default 512, as LARM's shipped part.yaml)")
    p.set_defaults(func=cmd_export)
