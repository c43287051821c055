"""LARM's released code against artgen.larm: the same model, the same loss, the same data.

    .venv/bin/pip install einops easydict calibur     # what LARM's modules import
    .venv/bin/python benchmarks/larm_official.py --larm-repo PATH
        -> docs/results/larm_official.json; docs/larm.md's table: results_tables.py

PATH is a checkout of github sylviayuan-sy/LARM (measured at 60dcdf0). The script
builds asset_specs/larm_paired.toml at a small size (a procedural table, 32 cameras x
3 states, 64 px), then:

* **model**: LARM's own ``model/larm_mask.py`` at a small size and at paper size, every
  weight random (norm gains too, so a swapped norm shows), saved as the official
  state dict (``module.decoder.*``, xyz branch included) and converted with
  ``artgen larm convert``; both models take one sample read through artgen's loader
  (3 + 3 inputs, one target), in float64 and in float32, and every output is
  compared (rgb, part and fg logits, depth in metres; input and target views);
* **loss**: ``model/loss_mask.py``'s terms on that prediction against artgen's
  ``larm_loss`` under ``configs/larm_official.toml``'s loss, the perceptual term
  included: both read one MatConvNet .mat file of random VGG-19 weights (written as
  MatConvNet lays them out, ``tests/helpers.matconvnet_file``), LARM's with its own
  ``PerceptualLoss``, artgen's with ``loss.perceptual_net = "larm"``;
* **back**: ``artgen larm convert --to larm`` of the converted checkpoint, loaded by
  LARM's own model with ``strict=True`` (as its ``inference/inference.py`` loads),
  computes what the original computed (``back_to_larm``, the largest difference);
* **data**: ``data/data_mask.py`` reads ``artgen export --format larm`` of the build;
  its item's images, masks, depth (/5 units), c2w, fxfycxcy and q against artgen's
  decoding of the same views.

Two things of LARM's code are bypassed in the float64 run only, each for a float32
cast that would otherwise cap the agreement at float32 precision: its ``patchify``
casts the input tokens to float32 when q is given (here q is appended after its
patchify, as its code does), and its RMSNorm computes the variance in float32.
Its module imports of wandb, torchvision and lpips (unused by what is compared) get
empty stand-ins.
"""
from __future__ import annotations

import argparse
import glob
import json
import os
import random
import subprocess
import sys
import tempfile
import time
import types
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "docs" / "results" / "larm_official.json"
SIZE, FRAMES = 64, 32
SIZES = {"small": dict(hidden=64, layers=2, linear=256),
         "paper": dict(hidden=768, layers=12, linear=4096)}
TOLERANCE = {"float64": 1e-10, "float32": 1e-5}


def import_official(repo: Path):
    """LARM's model, loss and data modules, imported from `repo`."""
    for name in ("wandb", "lpips", "torchvision", "torchvision.models",
                 "torchvision.transforms"):
        sys.modules.setdefault(name, types.ModuleType(name))
    sys.modules["torchvision.models"].vgg19 = sys.modules["torchvision.models"].VGG19_Weights \
        = None
    sys.path.insert(0, str(repo))
    import data.data_mask as data_mask
    import model.larm_mask as larm_mask
    import model.loss_mask as loss_mask
    import model.transformer_mask as transformer_mask
    return types.SimpleNamespace(model=larm_mask, loss=loss_mask, data=data_mask,
                                 transformer=transformer_mask)


def make_build(tmp: Path, size: int = SIZE, test_share: float = 0.0) -> Path:
    """asset_specs/larm_paired.toml (the LARM layout) shrunk: one procedural table,
    3 states, `size` px, pyrender; its split `test_share` (0: train, 1: test)."""
    from artgen.builder import Build
    from artgen.builder.recipe import parse_recipe
    from artgen.tomlconfig import read_toml
    path = ROOT / "asset_specs" / "larm_paired.toml"
    table = read_toml(path, "recipe")
    table["objects"] = {"source": "procedural", "specs": ["table"]}
    table["variants"] = {"per_joint": 1}
    table["plan"].update(views=FRAMES, states=[0.0, 0.5, 1.0])
    table["plan"]["camera"].update(width=size, height=size)
    table["render"] = {"backend": "pyrender"}
    table["split"] = {"test_share": test_share}
    Build(parse_recipe(table, str(path)), tmp / "build").run(progress=False)
    return tmp / "build"


def loader_batch(build: Path, dtype) -> tuple:
    """(inputs, targets, truth, batch) of the build's first sample via artgen's loader."""
    from artgen.larm.batch import prepare
    from artgen.shards.loader import LarmShards
    sample = next(iter(LarmShards(build, "train", 3, 1, SIZE, shuffle=False)))
    batch = {k: v[None] for k, v in sample.items() if torch.is_tensor(v)}
    batch = {k: v.to(dtype) if v.is_floating_point() else v for k, v in batch.items()}
    inputs, targets, truth = prepare(batch, 6, "cpu")
    cast = (lambda v: v.to(dtype))
    inputs.rays, inputs.rgb, inputs.q = cast(inputs.rays), cast(inputs.rgb), cast(inputs.q)
    targets.rays, targets.q = cast(targets.rays), cast(targets.q)
    truth = {s: {k: cast(v) for k, v in t.items()} for s, t in truth.items()}
    return inputs, targets, truth, batch


def randomize(model: torch.nn.Module, seed: int) -> None:
    """Every parameter random: linear weights as their init, norm gains 1 + N(0, 0.2)."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for name, p in model.named_parameters():
            if p.ndim == 1:
                p.copy_(1 + 0.2 * torch.randn(p.shape, generator=g))


def float64_faithful(official) -> None:
    """The two float32 casts of LARM's code bypassed (see the module docstring)."""
    t = official.transformer

    def rms(self, x):
        x = x * torch.rsqrt(x.pow(2).mean(-1, keepdim=True) + self.eps)
        return x * self.weight if self.weight is not None else x
    t.RMSNorm.forward = rms
    original = official.model.patchify

    def patchify(intrinsic, ext_in, ext_out, image, p, qpos_in=None, qpos_out=None):
        tin, tout, b, vi, vo = original(intrinsic, ext_in, ext_out, image, p)
        per_view = (image.shape[-2] // p) * (image.shape[-1] // p)
        q_in = qpos_in.repeat_interleave(vo, 0).reshape(b * vo, vi, 1) \
            .repeat_interleave(per_view, 1)
        q_out = qpos_out.reshape(b * vo, 1, 1).repeat_interleave(per_view, 1)
        return (torch.cat([tin, q_in.to(tin.dtype)], -1),
                torch.cat([tout, q_out.to(tout.dtype)], -1), b, vi, vo)
    official.model.patchify = patchify


def vgg_file(tmp: Path) -> Path:
    """A MatConvNet VGG-19 .mat of random weights (seeded), as LARM's loss reads it."""
    sys.path.insert(0, str(ROOT / "tests"))
    from helpers import matconvnet_file

    from artgen.larm.perceptual import Perceptual
    net = Perceptual(net="larm")
    g = torch.Generator().manual_seed(7)
    for m in net.features:
        if isinstance(m, torch.nn.Conv2d):
            m.weight.data.mul_(1 + 0.1 * torch.randn(m.weight.shape, generator=g))
            m.bias.data.normal_(0, 0.05, generator=g)
    path = tmp / "imagenet-vgg-verydeep-19.mat"
    matconvnet_file(path, net.features)
    return path


def official_loss(official, dtype, vgg: Path):
    """LARM's Loss, its perceptual network reading the .mat file `vgg`."""
    loss = official.loss.Loss.__new__(official.loss.Loss)
    torch.nn.Module.__init__(loss)
    loss.rgb_weight, loss.depth_weight, loss.device = 0.1, 2.0, "cpu"
    loss.mse = torch.nn.MSELoss(reduction="none")
    loss.mae = torch.nn.L1Loss(reduction="none")
    loss.mse_pm = torch.nn.MSELoss(reduction="none")
    loss.perceptual_loss_fn = official.loss.PerceptualLoss(weight_file=str(vgg)).to(dtype)
    return loss


def compare_model(official, size: str, dtype, build: Path, tmp: Path) -> dict:
    from artgen.larm import official as converter
    from artgen.larm.checkpoint import load_model
    from artgen.larm.losses import balanced_bce, bbox_region, larm_loss, plain_bce
    from artgen.larm.perceptual import Perceptual
    s, p = SIZES[size], 8
    torch.manual_seed(0)
    theirs = official.model.LARM(s["hidden"], s["layers"], 9 * p * p + 1, 6 * p * p + 1, p,
                                 s["linear"], SIZE, 1, 6, 1)
    randomize(theirs, 1)
    source = tmp / f"model_{size}.pth"
    torch.save({"module." + k: v for k, v in theirs.state_dict().items()}, source)
    converted = tmp / f"{size}.pt"
    converter.convert(source, converted, SIZE, overwrite=True)
    ours, state = load_model(converted)
    theirs, ours = theirs.eval().to(dtype), ours.eval().to(dtype)
    inputs, targets, truth, batch = loader_batch(build, dtype)
    image = torch.cat([inputs.rgb, torch.zeros_like(inputs.rgb[:, :1])], 1)
    with torch.no_grad():
        out = theirs(batch["fxfycxcy"], batch["c2w"][:, :6], batch["c2w"][:, 6:], image,
                     qpos_in=inputs.q, qpos_out=targets.q).permute(0, 1, 4, 2, 3)
        pred = ours(inputs, targets)
    # the way back: `convert --to larm` of the converted checkpoint, loaded strict by
    # LARM's own model (as its inference.py loads), computes what the original did
    back = tmp / f"{size}_back.pth"
    converter.to_larm(converted, back, overwrite=True)
    returned = official.model.LARM(s["hidden"], s["layers"], 9 * p * p + 1, 6 * p * p + 1,
                                   p, s["linear"], SIZE, 1, 6, 1)
    returned.load_state_dict({k[len("module."):]: v for k, v in
                              torch.load(back, weights_only=True).items()}, strict=True)
    with torch.no_grad():
        again = returned.eval().to(dtype)(
            batch["fxfycxcy"], batch["c2w"][:, :6], batch["c2w"][:, 6:], image,
            qpos_in=inputs.q, qpos_out=targets.q).permute(0, 1, 4, 2, 3)
    theirs_views = {"rgb": out[:, :, :3], "part": out[:, :, 3:4], "fg": out[:, :, 4:5],
                    "depth": out[:, :, 5:6] * converter.DEPTH_SCALE}
    diffs = {}
    for where, cut in (("input", slice(0, 6)), ("target", slice(6, 7))):
        for k, v in theirs_views.items():
            diffs[f"{where}_{k}"] = float((pred[where][k] - v[:, cut]).abs().max())
    diffs["back_to_larm"] = float((again - out).abs().max())
    # the loss, official terms against artgen's under the official config's weights
    weights = converter.official_config().loss
    vgg = vgg_file(tmp)
    gt = {k: torch.cat([truth["input"][k], truth["target"][k]], 1) for k in truth["input"]}
    masks = torch.cat([gt["part"], gt["fg"]], 2)
    terms, _ = official_loss(official, dtype, vgg)(
        out, truth["target"]["rgb"], masks, gt["depth"] / converter.DEPTH_SCALE,
        batch["fxfycxcy"], batch["c2w"])
    total, ours_terms = larm_loss(pred, truth, weights, (0.0, converter.DEPTH_SCALE),
                                  Perceptual(vgg, weights.perceptual_net).to(dtype))
    both = {k: torch.cat([pred["input"][k], pred["target"][k]], 1) for k in ("part",)}
    part = balanced_bce(both["part"], gt["part"])
    box = plain_bce(both["part"], gt["part"], bbox_region(gt["part"] > 0))
    pairs = {"mse": (ours_terms["mse"], terms["mse_loss"]),
             "perceptual": (ours_terms["perceptual"], terms["perceptual_loss"]),
             "fg": (ours_terms["fg"], terms["fg_mask_loss"]),
             "depth": (ours_terms["depth"], terms["depth_mae_loss"]),
             "part": (part, terms["part_mask_loss"]),
             "part_box": (box, terms["bbox_part_mask_loss"]),
             "total": (total, terms["loss"])}
    losses = {k: {"artgen": float(a), "official": float(b), "diff": float(abs(a - b)),
                  "relative": float(abs(a - b) / max(abs(float(b)), 1e-12))}
              for k, (a, b) in pairs.items()}
    # outputs in absolute terms; losses relative to their size (the perceptual term and
    # the total are sums of many float32 terms, a few units large)
    worst = max(max(diffs.values()), max(v["relative"] for v in losses.values()))
    return {"size": size, "dtype": str(dtype).replace("torch.", ""),
            "width": s["hidden"], "layers": s["layers"], "mlp": s["linear"],
            "parameters": sum(q.numel() for q in ours.parameters()),
            "official_tensors": state["provenance"]["tensors"],
            "dropped": len(state["provenance"]["dropped"]),
            "outputs": diffs, "losses": losses, "worst": worst,
            "tolerance": TOLERANCE[str(dtype).replace("torch.", "")],
            "within": worst <= TOLERANCE[str(dtype).replace("torch.", "")]}


def compare_data(official, build: Path, tmp: Path) -> dict:
    """data_mask.py's item from the LARM export against artgen's decoding of its views."""
    from artgen.shards.folder import BuildFolder
    from artgen.shards.decode import decode_sample
    out = tmp / "export"
    subprocess.run([sys.executable, "-m", "artgen.cli", "export", str(build), "--format",
                    "larm", "--resolution", str(SIZE), "--out", str(out)], check=True,
                   stdout=subprocess.DEVNULL)
    line = (out / "list.txt").read_text().split()[0]
    dataset = official.data.Dataset(str(out / "list.txt"), 7, SIZE, part_finetune=True)
    random.seed(7)
    paths = glob.glob(line.replace("opencv_cameras", "meta_*"))
    first, second = random.sample(range(FRAMES), 3), random.sample(range(FRAMES), 3)
    middle = random.sample(range(FRAMES * len(paths)), 1)
    random.seed(7)
    item = dataset[0]
    tags = [os.path.basename(c).split("_")[-1].replace(".json", "") for c in paths]
    chosen = [("0.00", i) for i in first] + [("1.00", i) for i in second] + \
        [(tags[m // FRAMES], m % FRAMES) for m in middle]
    key = Path(line).parent.name[len("views_"):]
    meta, members = BuildFolder(build).sample(key)
    states: dict[str, list[int]] = {}
    for i, v in enumerate(meta["views"]):
        states.setdefault(f"{v['q']:.2f}", []).append(i)
    views = [states[tag][ii] for tag, ii in chosen]
    ours = decode_sample(members, views, (SIZE, SIZE), meta=meta, rgb="fg_on_white")
    stored = decode_sample(members, views, (SIZE, SIZE), meta=meta)     # artgen's default
    fg = ours["fg"].numpy()
    masks = item["mask"].numpy().reshape(len(views), 2, SIZE, SIZE)     # part, fg
    depth_ours = ours["depth"].numpy() / 5.0
    depth_theirs = item["depth"].numpy().reshape(depth_ours.shape)
    image = np.abs(ours["rgb"].numpy() / 255.0 - item["image"].numpy()).max(1, keepdims=True)
    as_stored = np.abs(stored["rgb"].numpy() / 255.0 - item["image"].numpy()).max(1,
                                                                                 keepdims=True)
    outside = ~fg & (stored["rgb"].numpy() < 255).any(1, keepdims=True)  # not plain white
    return {"views": [f"{t}/{i:02d}" for t, i in chosen],
            "image_fg": float(image[fg].max()),
            "image_background": float(image[~fg & ~outside].max()),
            "image_fringe": float(image[outside].max(initial=0)),
            "image_fringe_stored": float(as_stored[outside].max(initial=0)),
            "fringe_pixels": int(outside.sum()), "pixels": int(fg.size),
            "part": float(np.abs(ours["part"].numpy() - masks[:, :1]).max()),
            "fg": float(np.abs(fg - masks[:, 1:]).max()),
            "depth_fg": float(np.abs((depth_ours - depth_theirs)[fg]).max()),
            "depth_background": sorted({float(x) for x in depth_theirs[~fg]}),
            "c2w": float(np.abs(ours["c2w"].numpy() - item["c2w"].numpy()).max()),
            "fxfycxcy": float(np.abs(ours["fxfycxcy"].numpy() - item["fxfycxcy"].numpy()).max()),
            "q": float(np.abs(ours["q"].numpy() - item["qpos"].numpy()).max())}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--larm-repo", type=Path, required=True, help="a LARM checkout")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args()
    official = import_official(args.larm_repo.resolve())
    commit = subprocess.run(["git", "-C", str(args.larm_repo), "rev-parse", "--short", "HEAD"],
                            capture_output=True, text=True).stdout.strip() or None
    start = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        build = make_build(tmp)
        rows = [compare_model(official, size, torch.float32, build, tmp) for size in SIZES]
        data = compare_data(official, build, tmp)
        float64_faithful(official)
        rows += [compare_model(official, size, torch.float64, build, tmp) for size in SIZES]
    result = {"larm_commit": commit, "image_size": SIZE, "rows": rows, "data": data,
              "seconds": round(time.perf_counter() - start, 1)}
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    for r in rows:
        print(f"{r['size']:5s} {r['dtype']:7s} worst difference {r['worst']:.2e} "
              f"(bar {r['tolerance']:g}): {'ok' if r['within'] else 'OVER'}")
    print(f"data: {json.dumps({k: v for k, v in data.items() if k != 'views'})}")
    print(f"wrote {args.out}")
    return 0 if all(r["within"] for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
