"""`artgen larm infer`: what a trained model predicts for new cameras and joint states.

Inputs come from a build (a sample's views, chosen as the loader chooses them: 3 at
q=0 and 3 at q=1 for articulated samples) or from a folder of the user's own posed
images with a ``cameras.json``::

    {"views": [{"image": "a.png", "c2w": [[...4x4, OpenCV...]],
                "fxfycxcy": [fx, fy, cx, cy], "q": 0.0}, ...]}

(intrinsics in pixels of the image as stored; images are resized to `size`). For a
target camera and q the model gives RGB, depth, foreground and part; a state sweep
(q from 0 to 1 at one camera) and a camera orbit (at one q) are written as frames and
an animated GIF.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from PIL import Image

from artgen.cameras import Camera, orbit_camera
from artgen.contract import DEPTH_CHANNEL
from artgen.errors import DataError, UsageError
from artgen.imageio import encode_exr
from artgen.larm.batch import plucker_rays
from artgen.larm.checkpoint import load_model
from artgen.larm.model import Views
from artgen.pictures import depth_image, mask_image
from artgen.shards.folder import BuildFolder
from artgen.shards.decode import choose_views, decode_sample


@dataclass
class Inputs:
    """The posed input views a prediction is made from."""
    rgb: torch.Tensor             # (V, 3, H, W) uint8
    cameras: list[Camera]
    q: list[float]
    name: str
    sample: dict | None = None    # the whole decoded sample (and its "meta"), from a build

    @property
    def size(self) -> tuple[int, int]:
        return tuple(self.rgb.shape[-2:])


def inputs_from_build(build: str | Path, key: str, inputs: int = 3,
                      size: int | None = None, seed: int = 0) -> Inputs:
    """`inputs` views at q=0 and at q=1 (all states for static samples) of a sample."""
    meta, members = BuildFolder(build).sample(key)
    qs = [v["q"] for v in meta["views"]]
    static = meta.get("kind") == "static"
    views = choose_views(qs, inputs, 0, np.random.default_rng(seed), pretrain=static)
    every = decode_sample(members, list(range(len(qs))), (size, size) if size else None,
                          meta=meta)
    cams = [Camera(c.double().numpy(), *f.tolist(), every["rgb"].shape[-1],
                   every["rgb"].shape[-2]) for c, f in zip(every["c2w"], every["fxfycxcy"])]
    return Inputs(every["rgb"][views], [cams[i] for i in views], [qs[i] for i in views],
                  key, {**every, "cameras": cams, "inputs": views, "meta": meta})


def inputs_from_folder(folder: str | Path, size: int | None = None) -> Inputs:
    """Posed images listed in `folder`/cameras.json (see the module docstring)."""
    folder = Path(folder)
    spec = folder / "cameras.json"
    if not spec.is_file():
        raise FileNotFoundError(f"{spec}: no cameras.json (see `artgen larm infer --help`)")
    views = json.loads(spec.read_text()).get("views", [])
    if not views:
        raise DataError(f"{spec}: no views")
    rgb, cams = [], []
    for i, v in enumerate(views):
        try:
            image = Image.open(folder / v["image"]).convert("RGB")
            c2w = np.asarray(v["c2w"], np.float64).reshape(4, 4)
            fx, fy, cx, cy = (float(x) for x in v["fxfycxcy"])
            float(v["q"])
        except (KeyError, ValueError, TypeError, OSError) as exc:
            raise DataError(f"{spec}: views[{i}]: {exc}") from None
        w, h = (size, size) if size else image.size
        cams.append(Camera(c2w, fx, fy, cx, cy, *image.size).scaled(w, h))
        rgb.append(np.asarray(image.resize((w, h), Image.Resampling.BILINEAR)))
    return Inputs(torch.from_numpy(np.stack(rgb)).permute(0, 3, 1, 2).contiguous(), cams,
                  [float(v["q"]) for v in views], folder.name)


def _rays(cameras: list[Camera], device) -> torch.Tensor:
    c2w = torch.tensor(np.stack([c.c2w for c in cameras]), dtype=torch.float32, device=device)
    f = torch.tensor([c.fxfycxcy for c in cameras], dtype=torch.float32, device=device)
    return plucker_rays(c2w, f, cameras[0].height, cameras[0].width)


DEFAULT_THRESHOLDS = {"fg": 0.5, "part": 0.5}


class Predictor:
    """A checkpoint's model, ready to predict target views from :class:`Inputs`.

    Its masks are its probabilities above `thresholds`: those `artgen larm calibrate`
    stored in the checkpoint, else 0.5."""

    def __init__(self, checkpoint: str | Path, device: str | None = None):
        self.device = torch.device(device or ("cuda" if torch.cuda.is_available() else "cpu"))
        self.model, self.state = load_model(checkpoint, self.device)
        stored = self.state.get("thresholds", {})
        self.thresholds = {k: float(stored.get(k, v)) for k, v in DEFAULT_THRESHOLDS.items()}

    @torch.no_grad()
    def __call__(self, inputs: Inputs, cameras: list[Camera], qs: list[float],
                 chunk: int = 8) -> list[dict]:
        """Per target: rgb (H, W, 3) uint8, depth (H, W) float32 (the depth head's
        value at every pixel), fg and part probabilities (H, W) float32, and fg_mask
        and part_mask (H, W) bool: the probabilities above :attr:`thresholds`."""
        h, w = inputs.size
        if any((c.height, c.width) != (h, w) for c in cameras):
            raise UsageError(f"target cameras must be {w}x{h} like the inputs")
        dev = self.device
        given = Views(_rays(inputs.cameras, dev)[None],
                      torch.tensor([inputs.q], dtype=torch.float32, device=dev),
                      inputs.rgb[None].to(dev).float() / 255)
        out = []
        for s in range(0, len(cameras), chunk):
            cams, q = cameras[s:s + chunk], qs[s:s + chunk]
            asked = Views(_rays(cams, dev)[None],
                          torch.tensor([q], dtype=torch.float32, device=dev))
            with torch.autocast("cuda", torch.bfloat16, enabled=dev.type == "cuda"):
                pred = self.model(given, asked)["target"]
            for i in range(len(cams)):
                item = {"rgb": (pred["rgb"][0, i].float().clamp(0, 1).permute(1, 2, 0)
                                .cpu().numpy() * 255 + 0.5).astype(np.uint8)}
                if "depth" in pred:
                    for name in ("fg", "part"):
                        item[name] = torch.sigmoid(pred[name][0, i, 0].float()).cpu().numpy()
                        item[f"{name}_mask"] = item[name] > self.thresholds[name]
                    item["depth"] = pred["depth"][0, i, 0].float().cpu().numpy()
                out.append(item)
        return out


def preview(item: dict) -> np.ndarray:
    """RGB | depth | masks side by side (what `infer` writes as preview.png)."""
    tiles = [item["rgb"]]
    if "depth" in item:
        tiles += [depth_image(item["depth"] * item["fg_mask"]),
                  mask_image(item["rgb"], item["fg_mask"], item["part_mask"])]
    return np.concatenate(tiles, 1)


def write_prediction(item: dict, folder: Path) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    Image.fromarray(item["rgb"]).save(folder / "rgb.png")
    if "depth" in item:
        depth = item["depth"] * item["fg_mask"]               # 0 is background
        (folder / "depth.exr").write_bytes(encode_exr({DEPTH_CHANNEL: depth}))
        for name in ("fg", "part"):
            Image.fromarray((item[name] * 255 + 0.5).astype(np.uint8)).save(folder / f"{name}.png")
    Image.fromarray(preview(item)).save(folder / "preview.png")


def write_animation(items: list[dict], folder: Path, name: str, fps: float = 8) -> Path:
    """Frames `folder`/name/NNN.png (previews) and `folder`/name.gif."""
    frames = [Image.fromarray(preview(i)) for i in items]
    (folder / name).mkdir(parents=True, exist_ok=True)
    for k, frame in enumerate(frames):
        frame.save(folder / name / f"{k:03d}.png")
    gif = folder / f"{name}.gif"
    frames[0].save(gif, save_all=True, append_images=frames[1:], loop=0,
                   duration=int(1000 / fps))
    return gif


def view_distance(inputs: Inputs) -> tuple[float, float]:
    """(mean camera distance to the origin, mean vertical fov in degrees) of the inputs."""
    d = np.mean([np.linalg.norm(c.c2w[:3, 3]) for c in inputs.cameras])
    fov = np.mean([np.degrees(2 * np.arctan(0.5 * c.height / c.fy)) for c in inputs.cameras])
    return float(d), float(fov)


def orbit(inputs: Inputs, frames: int, elevation_deg: float = 20.0,
          azimuth_range: tuple = (-90.0, 90.0)) -> list[Camera]:
    """Cameras around the object at the inputs' mean distance and field of view."""
    d, fov = view_distance(inputs)
    h, w = inputs.size
    return [orbit_camera(a, elevation_deg, d, fov, w, h)
            for a in np.linspace(*azimuth_range, frames)]
