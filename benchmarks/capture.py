"""A capture of rendered photos, scored against its truth (issue 54):

    .venv/bin/python benchmarks/capture.py

The microwave 7128's door at q = 0 and 1, 12 hand-held photos a state at 256 px
(artgen.capture.rendered), posed by its transforms.json in a phone's frame (a seeded
similarity of the object's), masks from the photos' alpha: `artgen capture` of them,
then the cameras against the truth after the best similarity (rotation, centre), the
object frame's up, centre and radius. Written to docs/results/capture.json (tables:
benchmarks/results_tables.py), and docs/figures/capture.png: photos, masks and the
inputs chosen.
"""
from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from PIL import Image

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from artgen.assets.loading import load  # noqa: E402
from artgen.capture.masks import alpha_mask  # noqa: E402
from artgen.capture.rendered import render_capture, score_capture  # noqa: E402
from artgen.capture.run import make_capture  # noqa: E402
from artgen.files import write_json  # noqa: E402
from artgen.pictures import label_rows  # noqa: E402

RESULTS = ROOT / "docs" / "results" / "capture.json"
FIGURE = ROOT / "docs" / "figures" / "capture.png"
OBJECT, JOINT, PER_STATE, SIZE = "7128", "joint_0", 12, 256
TILE = 96


def figure(capture) -> np.ndarray:
    """Rows: photos of each state, their masks drawn over them, the 3 + 3 inputs."""
    rows = {}
    for q in sorted({p.photo.q for p in capture.poses.posed}):
        posed = capture.poses.of_state(q)[:6]
        photos = [np.asarray(p.photo.image().convert("RGB").resize((TILE, TILE)))
                  for p in posed]
        over = []
        for p, shown in zip(posed, photos):
            mask = np.asarray(Image.fromarray(alpha_mask(p.photo)).resize((TILE, TILE)))
            tint = shown.copy()
            tint[mask] = (0.5 * tint[mask] + [0, 100, 200]).astype(np.uint8)
            over.append(tint)
        rows[f"photos q={q:g}"] = np.hstack(photos)
        rows[f"masks q={q:g}"] = np.hstack(over)
    rows["inputs"] = np.hstack([np.asarray(Image.fromarray(v.rgb).resize((TILE, TILE)))
                                for v in capture.inputs])
    return label_rows(rows)


def main() -> None:
    with tempfile.TemporaryDirectory(prefix="artgen-capture-") as tmp:
        tmp = Path(tmp)
        started = time.perf_counter()
        truth = render_capture(load(ROOT.parent / "shared" / "partnet_mobility" / OBJECT),
                               JOINT, tmp, per_state=PER_STATE, size=SIZE)
        rendered_s = time.perf_counter() - started
        started = time.perf_counter()
        capture = make_capture(tmp / "photos", tmp / "capture",
                               poses=tmp / "transforms.json", size=SIZE)
        record = {"object": OBJECT, "joint": JOINT, "photos_per_state": PER_STATE,
                  "size": SIZE, "poses": "transforms.json",
                  "render_s": round(rendered_s, 1),
                  "capture_s": round(time.perf_counter() - started, 1),
                  "shape_from": capture.frame.shape_from,
                  "up_from": capture.frame.up_from,
                  **score_capture(tmp / "capture" / "poses.json", truth)}
        FIGURE.parent.mkdir(parents=True, exist_ok=True)
        Image.fromarray(figure(capture)).save(FIGURE)
    write_json(RESULTS, {"rows": {"transforms.json": record}})
    print(record)


if __name__ == "__main__":
    main()
