"""Where do checkpoints lose RGB PSNR on the pixels the part does not move? Two tables
over the paired samples of a build (default: the small-scale reproduction's strips),
at every target camera seen at q = 0 and 1 that is no input's, at those two states:

1. Region PSNR (swept / still_fg / background, as `artgen larm test` splits them) with
   all 6 inputs, with only the 3 at the target's state, and with only the other 3.
   A model that draws the still object from one state's views alone loses nothing when
   the other state's views are taken away.
2. The background's PSNR by distance (px) from the true silhouette: a blurred or
   misplaced outline costs near the object, a tint costs everywhere.

    .venv/bin/python benchmarks/larm_still.py runs/larm_small/{model_pixel_8000,nostate_8000}/checkpoints/calibrated.pt
"""
from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
from scipy.ndimage import distance_transform_edt

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from artgen.scoring.paired import STRIP_STATES, Paired, paired_keys  # noqa: E402
from artgen.scoring.regions import REGIONS, region_masks  # noqa: E402
from artgen.larm.infer import Predictor  # noqa: E402
from artgen.metrics import psnr_from_mse  # noqa: E402

EDGES = (1, 2, 4, 8)     # background distance bins: <=1, (1,2], (2,4], (4,8], >8 px
SUBSETS = ("all 6", "same state 3", "other state 3")


def psnr(sums: np.ndarray) -> str:
    """'%7.2f' of the PSNR of pooled (squared error, pixels), '-' for no pixels."""
    error, count = sums
    return f"{psnr_from_mse(error / count):7.2f}" if count else f"{'-':>7s}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("checkpoints", nargs="+", type=Path)
    parser.add_argument("--build", default=str(ROOT / "runs" / "larm_small" / "strips"))
    parser.add_argument("--split", default="test")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    models = {p.parents[1].name: Predictor(p, "cpu") for p in args.checkpoints}
    size = next(iter(models.values())).state["config"]["data"]["size"]
    regions = {(m, s): np.zeros((len(REGIONS), 2)) for m in models for s in SUBSETS}
    distance = {m: np.zeros((len(EDGES) + 1, 2)) for m in models}
    cameras = 0
    for key in paired_keys(args.build, args.split):
        sample = Paired.load(args.build, key, size, args.seed)
        given = sample.given
        for seen in sample.cameras(STRIP_STATES):
            views = [seen[q] for q in STRIP_STATES]
            masks = region_masks(sample.rgb[views], sample.fg[views])
            cameras += 1
            for q in (0.0, 1.0):
                view = seen[q]
                truth, fg = sample.rgb[view], sample.fg[view]
                bins = np.digitize(distance_transform_edt(~fg), EDGES, right=True)
                chosen = {"all 6": list(range(len(given.q))),
                          "same state 3": [i for i, x in enumerate(given.q) if x == q],
                          "other state 3": [i for i, x in enumerate(given.q) if x != q]}
                for label, predictor in models.items():
                    for subset, idx in chosen.items():
                        fewer = replace(given, rgb=given.rgb[idx], q=[given.q[i] for i in idx],
                                        cameras=[given.cameras[i] for i in idx])
                        pred = predictor(fewer, [given.sample["cameras"][view]], [q])[0]
                        error = ((pred["rgb"] / np.float32(255) - truth) ** 2).mean(-1)
                        regions[label, subset] += [[error[m].sum(), m.sum()] for m in masks]
                        if subset == "all 6":
                            distance[label] += [[error[~fg & (bins == b)].sum(),
                                                 (~fg & (bins == b)).sum()]
                                                for b in range(len(EDGES) + 1)]
    w = max(16, *map(len, models))
    print(f"{args.build} (split {args.split}): {cameras} cameras, targets at q = 0 and 1")
    print(f"\nRGB PSNR by region with fewer inputs\n{'source':<{w}s} {'inputs':<13s} "
          + " ".join(f"{r:>10s}" for r in REGIONS))
    for (label, subset), sums in regions.items():
        print(f"{label:<{w}s} {subset:<13s} " + " ".join(f"{psnr(s):>10s}" for s in sums))
    names = ["<=1"] + [f"({a},{b}]" for a, b in zip(EDGES, EDGES[1:])] + [f">{EDGES[-1]}"]
    total = next(iter(distance.values()))[:, 1]
    print(f"\nbackground RGB PSNR by distance from the true silhouette (px)\n"
          f"{'source':<{w}s} " + " ".join(f"{n:>7s}" for n in names))
    print(f"{'share':<{w}s} " + " ".join(f"{c / total.sum():7.1%}" for c in total))
    for label, sums in distance.items():
        print(f"{label:<{w}s} " + " ".join(psnr(s) for s in sums))


if __name__ == "__main__":
    main()
