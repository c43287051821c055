"""Asset-stage timings: loading the real objects, drawing variants, generating objects.

Prints medians over repeated runs (seconds). Run: `make bench` or
`.venv/bin/python benchmarks/load.py [--repeat N]`.
"""
from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

from artgen.assets import TextureBank, builtin_specs, generate, load_object
from artgen.augment import _ATLAS_CACHE, make_variant

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "partnet_mobility"


def timed(fn, repeat: int) -> tuple[float, object]:
    times, result = [], None
    for _ in range(repeat):
        t = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times), result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeat", type=int, default=5)
    args = parser.parse_args()
    print(f"{'what':48s} {'median s':>9s}")
    if SHARED.is_dir():
        bank = TextureBank.from_dataset(SHARED)
        for oid in sorted(p.name for p in SHARED.iterdir() if p.is_dir()):
            seconds, obj = timed(lambda: load_object(SHARED / oid), args.repeat)
            faces = sum(len(p.mesh.faces) for l in obj.links.values() for p in l.parts)
            print(f"{'load ' + oid + f' ({obj.category}, {faces} faces)':48s} {seconds:9.3f}")
            joint = obj.movable_joints()[0].name
            _ATLAS_CACHE.clear()
            cold, _ = timed(lambda: make_variant(obj, joint, 0, 0, bank=bank), 1)
            warm, _ = timed(lambda: make_variant(obj, joint, 1, 0, bank=bank), args.repeat)
            print(f"{'  variant, first (xatlas UVs computed)':48s} {cold:9.3f}")
            print(f"{'  variant, next (UVs cached)':48s} {warm:9.3f}")
    else:
        print(f"(no real objects at {SHARED}; skipped)")
    with tempfile.TemporaryDirectory() as tmp:
        for spec in builtin_specs():
            seconds, folder = timed(lambda: generate(spec, 0, tmp), args.repeat)
            load, _ = timed(lambda: load_object(folder), args.repeat)
            print(f"{'generate + load ' + spec.name:48s} {seconds:9.3f} + {load:.3f}")


if __name__ == "__main__":
    main()
