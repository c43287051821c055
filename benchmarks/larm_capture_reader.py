"""LARM's own custom-inference path reads `artgen capture --format larm` (issue 54):

    .venv/bin/pip install einops easydict calibur     # what LARM's modules import
    .venv/bin/python benchmarks/larm_capture_reader.py --larm-repo PATH
        -> docs/results/larm_capture_reader.json; docs/capture.md's table:
           benchmarks/results_tables.py

PATH is a checkout of github sylviayuan-sy/LARM (measured at 60dcdf0). A rendered
capture of the microwave 7128's door (cut-outs posed by a transforms.json, 12 a state,
the inputs at 512 px: the released model's) is made with ``larm=True``; then, as LARM's
README runs a custom capture:

1. ``inference/make_input_from_render.py --in-dir CAPTURE/larm --out-json J --mode
   random`` (a subprocess: LARM's own K-means over the folder's views, no joint_info);
2. ``inference/inference.py``'s strict input loader, which its every mode uses
   (``_prepare_inputs_from_metadata_inputs``, ``_fill_inputs_tensors``: the RGBA images
   over white, the Blender c2w turned to OpenCV) and its intrinsics from J;
3. compared with artgen's reading of the same capture (``inputs_from_folder``): every
   input's image (0-1), c2w, fx fy cx cy and q.

inference.py imports Blender's ``mathutils`` (for a camera ring this path does not
use): an empty stand-in is given.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import types
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from artgen.assets.loading import load  # noqa: E402
from artgen.capture.rendered import render_capture  # noqa: E402
from artgen.capture.run import make_capture  # noqa: E402
from artgen.files import write_json  # noqa: E402

RESULTS = ROOT / "docs" / "results" / "larm_capture_reader.json"
OBJECT, JOINT, PER_STATE, SIZE = "7128", "joint_0", 12, 512


def official_inputs(repo: Path, consolidated: Path):
    """(images (6, 3, H, W), c2w (6, 4, 4), fxfycxcy, q tokens, image paths) as LARM's
    inference.py reads `consolidated`."""
    import torch

    from larm_official import import_official
    import_official(repo)
    mathutils = types.ModuleType("mathutils")
    mathutils.Vector = None
    sys.modules.setdefault("mathutils", mathutils)
    sys.path.insert(0, str(repo / "inference"))
    import inference as larm_inference
    data = json.loads(consolidated.read_text())
    inputs = larm_inference._get_inputs_map(data)
    qa, qb, keys_a, keys_b = larm_inference._prepare_inputs_from_metadata_inputs(
        inputs, str(consolidated), None, 6, None, None)
    k = np.asarray(data["intrinsics"], float)
    image = torch.zeros(1, 6, 3, SIZE, SIZE)
    extrinsic = torch.zeros(1, 6, 4, 4)
    larm_inference._fill_inputs_tensors(image, extrinsic, inputs, qa, qb, keys_a, keys_b,
                                        str(consolidated), None, torch.device("cpu"))
    paths = [inputs[qa][key]["image_path"] for key in keys_a] + \
        [inputs[qb][key]["image_path"] for key in keys_b]
    return (image[0].numpy(), extrinsic[0].numpy().astype(np.float64),
            [k[0, 0], k[1, 1], k[0, 2], k[1, 2]], [qa] * len(keys_a) + [qb] * len(keys_b),
            paths)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--larm-repo", type=Path, required=True)
    args = parser.parse_args()
    from artgen.larm.infer import inputs_from_folder
    with tempfile.TemporaryDirectory(prefix="artgen-larm-capture-") as tmp:
        tmp = Path(tmp)
        render_capture(load(ROOT.parent / "shared" / "partnet_mobility" / OBJECT), JOINT,
                       tmp, per_state=PER_STATE, size=256)
        make_capture(tmp / "photos", tmp / "capture", poses=tmp / "transforms.json",
                     size=SIZE, larm=True)
        consolidated = tmp / "input.json"
        run = subprocess.run([sys.executable, str(args.larm_repo / "inference" /
                                                  "make_input_from_render.py"),
                              "--in-dir", str(tmp / "capture" / "larm"), "--out-json",
                              str(consolidated), "--mode", "random", "--joint-info",
                              str(tmp / "none.json")],
                             capture_output=True, text=True, check=True)
        image, c2w, fxfycxcy, tokens, paths = official_inputs(args.larm_repo, consolidated)
        ours = inputs_from_folder(tmp / "capture")
        # artgen's inputs in its cameras.json order; LARM's by their color_{q}_in_{i}
        # files: the i-th input of a state in both (the larm/ layout's order)
        order = []
        for path in paths:
            q, i = Path(path).stem.split("_")[1], int(Path(path).stem.split("_")[-1])
            order.append([k for k, v in enumerate(ours.q) if f"{v:.2f}" == q][i])
        mine = ours.rgb.numpy()[order].astype(np.float64) / 255.0
        record = {
            "larm_commit": subprocess.run(["git", "-C", str(args.larm_repo), "rev-parse",
                                           "--short", "HEAD"], capture_output=True,
                                          text=True).stdout.strip() or "unknown",
            "object": OBJECT, "joint": JOINT, "size": SIZE,
            "make_input_lines": [line for line in run.stdout.splitlines() if "Input views"
                                 in line or "QPOS" in line],
            "inputs_read": len(paths),
            "image_max_diff": float(np.abs(image - mine).max()),
            "c2w_max_diff": float(max(np.abs(c2w[n] - ours.cameras[k].c2w).max()
                                      for n, k in enumerate(order))),
            "fxfycxcy_max_diff": float(max(np.abs(np.subtract(fxfycxcy,
                                                               ours.cameras[k].fxfycxcy)).max()
                                           for k in order)),
            "q_agree": all(float(t) == ours.q[k] for t, k in zip(tokens, order)),
        }
    print(json.dumps(record, indent=1))
    write_json(RESULTS, record)


if __name__ == "__main__":
    main()
