"""Captures of rendered photos, scored against their truth (issue 54):

    .venv/bin/python benchmarks/capture.py                 # every case
    .venv/bin/python benchmarks/capture.py --cases transforms

The microwave 7128's door at q = 0 and 1 (artgen.capture.rendered), hand-held photos:
"transforms": 12 a state at 256 px, cut-outs, posed by its transforms.json in a
phone's frame (a seeded similarity of the object's); "sfm": 14 a state at 384 px on a
textured plinth in a textured room (JPEG, noise, some shaken), posed by structure from
motion, masks given, and `--mask auto`'s masks against the rendered ones (IoU);
"sfm_seed1": the same with the render's seed 1 (another room, object texture, walk);
"sfm_seed2": seed 2, the validation capture `--mask auto`'s constants were chosen on
(HULL_SHARE, PLANE_CELLS in artgen.capture.masks), the others score them;
"sfm_1024": 30 a state at 1024 px, for the time structure from motion takes. Then the
cameras against the truth after the best similarity (rotation, centre), the object
frame's up, centre and radius; and the photo checks of the room cases against what was
done to the photos (the shaken ones flagged blurred? the true masks agreeing with the
points, one moved off the object not). Written to docs/results/capture.json (tables:
benchmarks/results_tables.py), docs/figures/capture.png (from "transforms"): photos,
masks and the inputs chosen, and docs/figures/capture_report.jpg and
capture_cameras.png (from "sfm"): the report's contact sheet and recovered cameras.
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from PIL import Image

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from artgen.assets.loading import load  # noqa: E402
from artgen.capture.checks import mask_agreements  # noqa: E402
from artgen.capture.frame import object_points  # noqa: E402
from artgen.capture.masks import alpha_mask, auto_mask, auto_masks  # noqa: E402
from artgen.capture.rendered import render_capture, score_capture  # noqa: E402
from artgen.capture.run import make_capture  # noqa: E402
from artgen.files import write_json  # noqa: E402
from artgen.pictures import label_rows  # noqa: E402

RESULTS = ROOT / "docs" / "results" / "capture.json"
FIGURE = ROOT / "docs" / "figures" / "capture.png"
REPORT_FIGURE = ROOT / "docs" / "figures" / "capture_report.jpg"
CAMERAS_FIGURE = ROOT / "docs" / "figures" / "capture_cameras.png"
OBJECT, JOINT = "7128", "joint_0"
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


def photo_checks(capture, truth, masks: Path) -> dict:
    """The checks against the truth: the shaken photos and those flagged blurred, the
    sharpness of each kind, the true masks' agreement with the points, and that of one
    mask per state moved a quarter of the photo sideways (the worst of them)."""
    shaken = set(truth.blurred)
    flagged = {c.name for c in capture.checks if c.blurred}
    sharp = {c.name: c.sharpness for c in capture.checks}
    agree = [c.mask_agreement for c in capture.checks if c.mask_agreement is not None]
    moved = []
    for q in sorted({p.photo.q for p in capture.poses.posed}):
        group = capture.poses.of_state(q)
        given = [np.asarray(Image.open(masks / Path(p.photo.name).with_suffix(".png"))) > 0
                 for p in group]
        given[0] = np.roll(given[0], given[0].shape[1] // 4, axis=1)
        moved.append(mask_agreements(group, given, capture.poses.points)[0])
    return {"shaken": len(shaken), "flagged": len(flagged), "both": len(shaken & flagged),
            "sharpness_shaken_max": max((sharp[n] for n in shaken), default=None),
            "sharpness_sharp_min": min(v for n, v in sharp.items() if n not in shaken),
            "mask_agreement_min": min(agree) if agree else None,
            "moved_mask_agreement_max": max((m for m in moved if m is not None),
                                            default=None)}


CASES = {"transforms": (12, 256, False, 0), "sfm": (14, 384, True, 0),
         "sfm_seed1": (14, 384, True, 1), "sfm_seed2": (14, 384, True, 2),
         "sfm_1024": (30, 1024, True, 0)}


def run_case(name: str, tmp: Path) -> dict:
    per_state, size, room, seed = CASES[name]
    started = time.perf_counter()
    truth = render_capture(load(ROOT.parent / "shared" / "partnet_mobility" / OBJECT),
                           JOINT, tmp, per_state=per_state, size=size, room=room, seed=seed)
    rendered_s = time.perf_counter() - started
    started = time.perf_counter()
    capture = make_capture(tmp / "photos", tmp / "capture",
                           poses=None if room else tmp / "transforms.json",
                           mask=str(tmp / "masks") if room else "alpha", size=256)
    record = {"object": OBJECT, "joint": JOINT, "photos_per_state": per_state,
              "size": size, "seed": seed, "poses": capture.poses.source, "room": room,
              "render_s": round(rendered_s, 1),
              "capture_s": round(time.perf_counter() - started, 1),
              "reprojection_px": capture.poses.reprojection_px,
              "sfm_s": {k: round(v, 1) for k, v in capture.poses.seconds.items()},
              "shape_from": capture.frame.shape_from, "up_from": capture.frame.up_from,
              **score_capture(tmp / "capture" / "poses.json", truth)}
    if room:
        record["checks"] = photo_checks(capture, truth, tmp / "masks")
    if name == "sfm":
        Image.open(tmp / "capture" / "report" / "photos.png").save(REPORT_FIGURE, quality=85)
        Image.open(tmp / "capture" / "report" / "scene.png").save(CAMERAS_FIGURE)
    if name.startswith("sfm") and size < 1024:
        want = [np.asarray(Image.open(tmp / "masks" / Path(p.photo.name).with_suffix(
            ".png"))) > 0 for p in capture.poses.posed]
        points, sphere = object_points(capture.poses.points,
                                       [p.camera for p in capture.poses.posed])
        first = [auto_mask(p.photo, p.camera, points, sphere) for p in capture.poses.posed]
        for key, masks in (("auto_mask_iou", auto_masks(capture.poses)),
                           ("auto_mask_iou_first", first)):
            ious = [float((a & b).sum() / (a | b).sum()) for a, b in zip(masks, want)]
            record[key] = {"median": float(np.median(ious)), "min": min(ious)}
    if name == "transforms":
        FIGURE.parent.mkdir(parents=True, exist_ok=True)
        Image.fromarray(figure(capture)).save(FIGURE)
    return record


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", nargs="+", default=list(CASES), choices=list(CASES))
    args = parser.parse_args()
    results = json.loads(RESULTS.read_text()) if RESULTS.is_file() else {"rows": {}}
    for name in args.cases:
        with tempfile.TemporaryDirectory(prefix="artgen-capture-") as tmp:
            results["rows"][name] = run_case(name, Path(tmp))
        print(name, results["rows"][name], flush=True)
        write_json(RESULTS, results)


if __name__ == "__main__":
    main()
