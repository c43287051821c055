"""Joint estimation from the oracle views, on every limited joint of the shared real
PartNet-Mobility objects and of the built-in procedural ones, at the settings
`artgen eval` uses (`estimate_joint` defaults: 8 cameras, 5 states, 256 px, part-aimed
views). Prints per joint the type chosen, the axis error (degrees), the axis line's
distance (revolute; normalized units), the range error (relative) and the seconds, then
how many joints meet the bar tests/test_recon_oracle.py holds a few of them to (type
right, axis within 2 degrees and signed as in the URDF, origin within 0.02, range
within 5%). A run over every object is written to docs/results/joints.json; the table
in docs/benchmarks.md is made from it by benchmarks/results_tables.py.

    .venv/bin/python benchmarks/joints.py                     # about 8 minutes here
    .venv/bin/python benchmarks/joints.py --objects 7128 oven  # some objects only
"""
from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

from artgen.assets import builtin_specs, load
from artgen.files import write_json
from artgen.recon.evaluate import variants_of
from artgen.recon.joints import estimate_joint
from artgen.contract import OBJECT_RADIUS
from artgen.recon.metrics import axis_angle_error, line_distance
from artgen.recon.sources import OracleSource
from artgen.render.pyrender_backend import PyrenderRenderer

SHARED = Path(__file__).resolve().parents[2] / "shared" / "partnet_mobility"
OUT = Path(__file__).resolve().parents[1] / "docs" / "results" / "joints.json"


def objects(root: Path, only: list[str]) -> dict:
    """name -> loaded object: the real ones under `root` (when there), then the
    procedural built-ins (generated with seed 0)."""
    paths = {p.name: p for p in sorted(root.iterdir()) if (p / "mobility.urdf").is_file()} \
        if root.is_dir() else {}
    paths.update({spec.name: spec.path for spec in builtin_specs()})
    return {name: load(path) for name, path in paths.items() if not only or name in only}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data-root", type=Path, default=SHARED)
    parser.add_argument("--objects", nargs="*", default=[], help="names or ids (default all)")
    args = parser.parse_args()
    renderer = PyrenderRenderer()
    print(f"{'object':18s} {'joint':8s} {'type':10s} {'chosen':10s} {'axis deg':>8s} "
          f"{'origin':>7s} {'range':>7s} {'s':>5s}")
    rows = []
    for name, obj in objects(args.data_root, args.objects).items():
        for v in variants_of(obj):
            truth = v.object.joints[v.joint]
            t0 = time.perf_counter()
            est = estimate_joint(OracleSource(v, renderer), "auto")
            seconds = time.perf_counter() - t0
            axis = math.degrees(axis_angle_error(est.axis, truth.axis))
            origin = (line_distance(est.origin, est.axis, truth.origin, truth.axis,
                                    within=OBJECT_RADIUS) if truth.type == "revolute" else 0.0)
            rng = abs(est.range - truth.range) / truth.range
            ok = (est.type == truth.type and axis < 2 and est.axis @ truth.axis > 0
                  and origin < 0.02 and rng < 0.05)
            rows.append({"object": name, "joint": v.joint, "type": truth.type,
                         "chosen": est.type, "axis_deg": axis, "origin": origin,
                         "range_error": rng, "seconds": seconds, "within_bar": bool(ok)})
            print(f"{name:18s} {v.joint:8s} {truth.type:10s} {est.type:10s} {axis:8.2f} "
                  f"{origin:7.4f} {rng:7.3f} {seconds:5.0f}{'' if ok else '  <- off'}",
                  flush=True)
    renderer.close()
    n = len(rows)
    print(f"\n{n} joints: type right {sum(r['type'] == r['chosen'] for r in rows)}/{n}, "
          f"within the test bar {sum(r['within_bar'] for r in rows)}/{n}; "
          f"{sum(r['seconds'] for r in rows) / max(n, 1):.0f} s per joint")
    if not args.objects and args.data_root == SHARED:
        write_json(OUT, {"command": "python benchmarks/joints.py", "rows": rows})
        print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
