"""Build and loader throughput: `python benchmarks/build.py`.

1. The demo recipe (asset_specs/demo.toml) built from scratch with 1 and 2 local
   workers and with Ray (2 workers): views per second.
2. The loader on builds at 256 and 512 (32 views per variant, 7 views per LARM sample:
   3 + 3 inputs, 1 target) with 0, 1 and 2 DataLoader workers, against the raw cost of
   decoding the same PNG/EXR files in a plain loop in this process: samples per second
   and the ratio (loader time per sample over decode time per sample, 0 workers), with
   the shuffle buffer on (its default size), and the memory that buffer holds.
"""
from __future__ import annotations

import argparse
import json
import shutil
import tempfile
import time
from pathlib import Path

from artgen.builder import Build, load_recipe
from artgen.contract import META, member
from artgen.shards.loader import SHUFFLE_BUFFER

ROOT = Path(__file__).resolve().parents[1]
LOADER_RECIPE = """
name = "loader-bench-{size}"
[objects]
source = "procedural"
specs = ["storage_furniture", "refrigerator", "microwave"]
[variants]
per_joint = 4
[plan]
views = 32
[plan.camera]
width = {size}
height = {size}
[split]
test_share = 0.0
[shards]
samples_per_shard = 4
"""


def bench_build(workdir: Path) -> None:
    recipe = load_recipe(ROOT / "asset_specs" / "demo.toml")
    for executor, workers in (("local", 1), ("local", 2), ("ray", 2)):
        out = workdir / f"demo-{executor}-{workers}"
        t0 = time.perf_counter()
        summary = Build(recipe, out).run(workers, executor, progress=False)
        seconds = time.perf_counter() - t0
        views = summary.samples * summary.views
        print(f"build demo ({summary.samples} variants, {views} views, "
              f"{recipe.plan.camera.width}px) {executor} x{workers}: {seconds:.1f}s, "
              f"{views / seconds:.1f} views/s (start-up and planning included)")
        shutil.rmtree(out)
    try:
        import ray
        ray.shutdown()
    except ImportError:
        pass


def _decode_baseline(folder: Path, samples: int) -> float:
    """Seconds per sample to decode the 7 chosen views' files in a plain loop."""
    import numpy as np

    from artgen.shards.folder import BuildFolder
    from artgen.imageio import decode_exr, decode_png
    from artgen.shards.decode import choose_views
    loaded = list(BuildFolder(folder).samples("train"))
    loaded = loaded[:samples]
    chosen = []
    for key, members in loaded:
        qs = [v["q"] for v in json.loads(members[META])["views"]]
        chosen.append(choose_views(qs, 3, 1, np.random.default_rng(0)))
    t0 = time.perf_counter()
    for (key, members), views in zip(loaded, chosen):
        for i in views:
            decode_png(members[member(i, "rgb")])
            decode_exr(members[member(i, "depth")])
            decode_png(members[member(i, "fg")])
            decode_png(members[member(i, "part")])
    return (time.perf_counter() - t0) / len(loaded)


def _buffer_bytes(folder: Path) -> float:
    """Mean encoded bytes of the members the loader keeps per sample (7 views)."""
    import numpy as np

    from artgen.contract import view_members
    from artgen.shards.folder import BuildFolder
    from artgen.shards.decode import choose_views
    sizes = []
    for key, members in BuildFolder(folder).samples("train"):
        qs = [v["q"] for v in json.loads(members[META])["views"]]
        views = choose_views(qs, 3, 1, np.random.default_rng(0))
        sizes.append(sum(len(members[m]) for m in view_members(views)))
    return float(np.mean(sizes))


def _loader_rate(folder: Path, workers: int, epochs: int = 1) -> tuple[float, int]:
    from torch.utils.data import DataLoader

    from artgen.shards.loader import LarmShards
    ds = LarmShards(folder, inputs=3, targets=1, seed=0)
    n, t0 = 0, time.perf_counter()
    for epoch in range(epochs):
        ds.set_epoch(epoch)
        for batch in DataLoader(ds, batch_size=None, num_workers=workers):
            n += 1
    return (time.perf_counter() - t0) / n, n


def bench_loader(workdir: Path, sizes) -> None:
    for size in sizes:
        recipe_path = workdir / f"loader{size}.toml"
        recipe_path.write_text(LOADER_RECIPE.format(size=size))
        out = workdir / f"loader{size}"
        Build(load_recipe(recipe_path), out).run(2, progress=False)
        decode, inline = [], []
        for _ in range(5):                       # interleaved, best of 5
            decode.append(_decode_baseline(out, 10_000))
            inline.append(_loader_rate(out, 0)[0])
        decode, inline = min(decode), min(inline)
        print(f"loader {size}px, 7 views/sample, 0 workers: {1 / inline:.1f} samples/s vs "
              f"plain decode of the same files {1 / decode:.1f}: ratio "
              f"{inline / decode:.2f} (target <= 1.3)")
        print(f"loader {size}px: the shuffle buffer ({SHUFFLE_BUFFER} samples) holds "
              f"{_buffer_bytes(out) * SHUFFLE_BUFFER / 1e6:.0f} MB per reader (7 views per "
              "sample, kept encoded)")
        for workers in (1, 2):
            per_sample, n = _loader_rate(out, workers, epochs=3)
            print(f"loader {size}px, 7 views/sample, {workers} workers: "
                  f"{1 / per_sample:.1f} samples/s ({n} samples, worker start-up included)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[256, 512])
    parser.add_argument("--skip", nargs="*", default=[], choices=["build", "loader"])
    args = parser.parse_args()
    workdir = Path(tempfile.mkdtemp(prefix="artgen-bench-"))
    try:
        if "build" not in args.skip:
            bench_build(workdir)
        if "loader" not in args.skip:
            bench_loader(workdir, args.sizes)
    finally:
        shutil.rmtree(workdir, ignore_errors=True)


if __name__ == "__main__":
    main()
