"""QA cost: `python benchmarks/qa.py`. Seconds per sample for the full check set at 256
and 512 (32 views per sample), against the render time of the same samples."""
from __future__ import annotations

import shutil
import tempfile
import time
from pathlib import Path

from artgen.builder import Build, load_recipe
from artgen.qa import check_sample
from artgen.shards import read_tar

RECIPE = """
name = "qa-bench-{size}"
[objects]
source = "procedural"
specs = ["storage_furniture", "microwave"]
[variants]
per_joint = 2
[plan]
views = 32
[plan.camera]
width = {size}
height = {size}
[split]
test_share = 0.0
"""


def main() -> None:
    work = Path(tempfile.mkdtemp(prefix="artgen-qa-bench-"))
    try:
        for size in (256, 512):
            (work / "r.toml").write_text(RECIPE.format(size=size))
            out = work / f"b{size}"
            summary = Build(load_recipe(work / "r.toml"), out).run(1, progress=False)
            render = summary.seconds / summary.samples
            samples = [(k, m) for p in sorted(out.glob("*.tar")) for k, m in read_tar(p).items()]
            t0 = time.perf_counter()
            for key, members in samples:
                check_sample(key, members)
            qa = (time.perf_counter() - t0) / len(samples)
            print(f"qa {size}px, 32 views: {qa:.3f} s/sample vs render {render:.3f} s/sample"
                  f" (pyrender, 1 worker): ratio {qa / render:.2f}")
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
