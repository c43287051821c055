"""artgen.larm: model shapes and attention structure, every loss term against a
hand-computed value, stage growing, training on a demo-recipe build (PSNR gain, exact
resume, DDP), inference from a build and from a folder of posed images."""
import json
import math
import os
import shutil
import tomllib
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")
import torch.nn.functional as F  # noqa: E402

from artgen.builder import Build  # noqa: E402
from artgen.builder.recipe import parse_recipe  # noqa: E402
from artgen.cameras import Camera, look_at, plucker  # noqa: E402
from artgen.errors import (  # noqa: E402
    DataError,
    SpecError,  # noqa: E402
    UsageError,
)
from artgen.larm import checkpoint  # noqa: E402
from artgen.larm.batch import plucker_rays  # noqa: E402
from artgen.larm.config import LossConfig, ModelConfig, parse_config  # noqa: E402
from artgen.larm.losses import balanced_bce, bbox_region, depth_l1, larm_loss, view_psnr  # noqa: E402,E501
from artgen.larm.model import LARM, Views, patchify, unpatchify  # noqa: E402
from artgen.larm.perceptual import OFFLINE, VGG16, VGG19, Perceptual, vgg_features  # noqa: E402
from shared_builds import shared_build  # noqa: E402

# the published constants, written out so that a wrong value in the modules fails
CRN_LAYERS = (3, 8, 13, 22, 31)            # ReLU after conv1_2 .. conv5_2 in vgg19
CRN_WEIGHTS = (1 / 2.6, 1 / 4.8, 1 / 3.7, 1 / 5.6, 10 / 1.5)
LPIPS_LAYERS = (3, 8, 15, 22, 29)          # ReLU after conv1_2 .. conv5_3 in vgg16

REPO = Path(__file__).resolve().parents[1]
TINY = dict(width=32, layers=2, heads=4)
KEY = "refrigerator-0_joint_0_000"


@pytest.fixture(scope="module")
def build(tmp_path_factory):
    return shared_build(tmp_path_factory, "demo")


def views(b=2, v=3, h=16, w=16, rgb=True, seed=0):
    g = torch.Generator().manual_seed(seed)
    return Views(torch.randn(b, v, 6, h, w, generator=g), torch.rand(b, v, generator=g),
                 torch.rand(b, v, 3, h, w, generator=g) if rgb else None)


def train_config(build, **over):
    table = {"model": dict(TINY), "data": {"build": str(build), "size": 64, "workers": 0,
                                           "targets": 2, "keys": [KEY]},
             "optim": {"lr": 2e-3, "warmup_steps": 5, "steps": 100, "batch_size": 1},
             "log": {"every": 1, "samples_every": 0, "checkpoint_every": 1000}}
    for name, values in over.items():
        table.setdefault(name, {}).update(values)
    return parse_config(table)


# -- model -----------------------------------------------------------------------------
def test_patchify_inverts_and_orders_features_channel_then_pixel():
    x = torch.arange(2 * 3 * 4 * 8, dtype=torch.float32).reshape(1, 2, 3, 4, 8)
    t = patchify(x, 4)
    assert t.shape == (1, 2 * 1 * 2, 3 * 16)
    assert torch.equal(t[0, 1, :16], x[0, 0, 0, :, 4:].flatten())   # view 0, patch (0,1), R
    assert torch.equal(unpatchify(t, 2, 3, 4, 8, 4), x)


def test_plucker_rays_match_the_camera_module():
    cam = Camera(look_at([1.5, -0.4, 0.6], [0.05, 0, 0]), 50.0, 52.0, 17.0, 11.5, 32, 24)
    ours = plucker_rays(torch.tensor(cam.c2w, dtype=torch.float64)[None],
                        torch.tensor(cam.fxfycxcy, dtype=torch.float64)[None], 24, 32)[0]
    np.testing.assert_allclose(ours.permute(1, 2, 0).numpy(), plucker(cam), atol=1e-6)


@pytest.mark.parametrize("attention", ["full", "shared"])
def test_outputs_have_every_head_and_targets_do_not_see_each_other(attention):
    torch.manual_seed(0)
    model = LARM(ModelConfig(**TINY, attention=attention)).eval()
    inputs, targets = views(v=6), views(v=3, rgb=False, seed=1)
    out = model(inputs, targets)
    assert {k: tuple(v.shape) for k, v in out["target"].items()} == {
        "rgb": (2, 3, 3, 16, 16), "depth": (2, 3, 1, 16, 16),
        "fg": (2, 3, 1, 16, 16), "part": (2, 3, 1, 16, 16)}
    assert out["input"]["rgb"].shape == (2, 6, 3, 16, 16)
    assert 0 <= out["target"]["rgb"].min() and out["target"]["rgb"].max() <= 1
    lo, hi = model.config.depth_range
    assert lo <= out["target"]["depth"].min() and out["target"]["depth"].max() <= hi
    alone = model(inputs, Views(targets.rays[:, 2:], targets.q[:, 2:]))["target"]
    torch.testing.assert_close(alone["rgb"][:, 0], out["target"]["rgb"][:, 2])
    # a different q changes the prediction: the state reaches the tokens
    moved = model(inputs, Views(targets.rays[:, 2:], targets.q[:, 2:] + 0.5))["target"]
    assert (moved["rgb"] - alone["rgb"]).abs().max() > 1e-4


def test_shared_attention_encodes_inputs_independently_of_the_targets():
    torch.manual_seed(0)
    inputs = views(v=6)
    shared = LARM(ModelConfig(**TINY, attention="shared")).eval()
    full = LARM(ModelConfig(**TINY, attention="full")).eval()
    full.load_state_dict(shared.state_dict())
    a, b = views(v=1, rgb=False, seed=1), views(v=1, rgb=False, seed=2)
    torch.testing.assert_close(shared(inputs, a)["input"]["rgb"], shared(inputs, b)["input"]["rgb"])
    # in the paper's full attention the inputs attend to the target
    assert (full(inputs, a)["input"]["rgb"] - full(inputs, b)["input"]["rgb"]).abs().max() > 1e-5
    assert shared.tokens(6, 4, 64, 64) == 10 * 64 and full.tokens(6, 4, 64, 64) == 4 * 7 * 64


def test_pixel_state_is_the_token_state_with_its_weight_spread_over_the_pixels():
    """q as an image channel feeds each patch vector p * p copies of q; with the token
    encoding's q weight set to the sum of those copies' weights the two models agree,
    so each view's q lands on that view's tokens and nowhere else."""
    torch.manual_seed(0)
    pixel = LARM(ModelConfig(**TINY, patch=4, state_encoding="pixel")).eval()
    token = LARM(ModelConfig(**TINY, patch=4)).eval()
    state = pixel.state_dict()
    for name, channels in (("input_tokenizer", 9), ("target_tokenizer", 6)):
        w = state[f"{name}.weight"]                  # (d, (channels + 1) * 16)
        assert w.shape[1] == (channels + 1) * 16
        with torch.no_grad():                        # q's part of the token, made large
            w[:, channels * 16:] *= 20
        state[f"{name}.weight"] = torch.cat([w[:, :channels * 16],
                                             w[:, channels * 16:].sum(1, keepdim=True)], 1)
    token.load_state_dict(state)
    inputs, targets = views(v=6), views(v=2, rgb=False, seed=1)
    before = pixel(inputs, targets)
    torch.testing.assert_close(before, token(inputs, targets))
    # another state at input view 4 changes that view's own tokens, and both models alike
    inputs.q[:, 4] = 1 - inputs.q[:, 4]
    moved = pixel(inputs, targets)
    torch.testing.assert_close(moved, token(inputs, targets))
    change = (moved["input"]["rgb"] - before["input"]["rgb"]).abs().amax((0, 2, 3, 4))
    assert change[4] > 1e-3 and change[4] > 10 * change[[0, 1, 2, 3, 5]].max()


def test_a_scaled_token_state_starts_as_the_plain_one_and_moves_q_scale_times_faster():
    """state_scale s: the same function at initialisation (q's weights start / s) and,
    under Adam, s times the step in what q contributes (w * s), the rest unchanged."""
    models = {}
    for scale in (1.0, 64.0):
        torch.manual_seed(0)
        models[scale] = LARM(ModelConfig(**TINY, state_scale=scale))
    inputs, targets = views(v=6), views(v=2, rgb=False, seed=1)
    torch.testing.assert_close(models[1.0](inputs, targets), models[64.0](inputs, targets))
    moved = {}
    for scale, model in models.items():
        w = model.target_tokenizer.weight
        before = w.detach().clone()
        opt = torch.optim.Adam(model.parameters(), lr=1e-3)
        model(inputs, targets)["target"]["rgb"].square().mean().backward()
        opt.step()
        moved[scale] = ((w.detach() - before)[:, -1] * scale, (w.detach() - before)[:, :-1])
    torch.testing.assert_close(moved[64.0][0], 64 * moved[1.0][0], rtol=1e-2, atol=1e-8)
    torch.testing.assert_close(moved[64.0][1], moved[1.0][1], rtol=1e-2, atol=1e-8)
    with pytest.raises(SpecError, match="model.state_scale"):
        parse_config({"model": {"state_scale": 4.0, "state_encoding": "pixel"}})


def test_gradient_checkpointing_gives_the_same_gradients():
    torch.manual_seed(0)
    plain = LARM(ModelConfig(**TINY))
    ckpt = LARM(ModelConfig(**TINY, checkpointing=True))
    ckpt.load_state_dict(plain.state_dict())
    grads = []
    for model in (plain, ckpt):
        out = model(views(v=6), views(v=2, rgb=False, seed=1))
        out["target"]["rgb"].mean().backward()
        grads.append(model.blocks[0].qkv.weight.grad.clone())
    torch.testing.assert_close(grads[0], grads[1])


def test_model_has_no_biases():
    model = LARM(ModelConfig(**TINY))
    assert not [n for n, _ in model.named_parameters() if n.endswith(".bias")]


# -- losses ----------------------------------------------------------------------------
def bce(x, y):
    return -(y * math.log(1 / (1 + math.exp(-x))) + (1 - y) * math.log(1 - 1 / (1 + math.exp(-x))))


def test_balanced_bce_averages_classes_separately():
    logits = torch.tensor([2.0, -1.0, 0.5, 0.0]).view(1, 1, 1, 2, 2)
    target = torch.tensor([1.0, 0.0, 0.0, 0.0]).view(1, 1, 1, 2, 2)
    pos = bce(2.0, 1)
    neg = (bce(-1.0, 0) + bce(0.5, 0) + bce(0.0, 0)) / 3
    assert float(balanced_bce(logits, target)) == pytest.approx((pos + neg) / 2, rel=1e-6)
    # a view with only negatives uses them alone; an empty region adds nothing
    none = torch.zeros_like(target)
    assert float(balanced_bce(logits, none)) == pytest.approx(
        (bce(2.0, 0) + bce(-1.0, 0) + bce(0.5, 0) + bce(0.0, 0)) / 4, rel=1e-6)
    two = balanced_bce(torch.cat([logits, logits], 1), torch.cat([target, target], 1),
                       torch.cat([torch.ones_like(target), torch.zeros_like(target)], 1))
    assert float(two) == pytest.approx((pos + neg) / 2, rel=1e-6)


def test_bbox_region_is_the_masks_bounding_box():
    mask = torch.zeros(1, 1, 1, 5, 6, dtype=torch.bool)
    mask[..., 1, 4] = mask[..., 3, 2] = True
    box = bbox_region(mask)[0, 0, 0]
    expected = torch.zeros(5, 6, dtype=torch.bool)
    expected[1:4, 2:5] = True
    assert torch.equal(box, expected)
    assert not bbox_region(torch.zeros_like(mask)).any()


def test_depth_l1_over_foreground_in_units_of_the_range():
    pred = torch.tensor([1.0, 2.0, 3.0, 9.0]).view(1, 1, 1, 2, 2)
    gt = torch.tensor([1.5, 2.0, 2.0, 0.0]).view(1, 1, 1, 2, 2)
    fg = torch.tensor([1.0, 1.0, 1.0, 0.0]).view(1, 1, 1, 2, 2)
    assert float(depth_l1(pred, gt, fg, (0.5, 3.0))) == pytest.approx((0.5 + 0 + 1) / 3 / 2.5)


def test_psnr_is_per_view_then_averaged():
    gt = torch.zeros(1, 2, 3, 2, 2)
    pred = torch.stack([torch.full((3, 2, 2), 0.1), torch.full((3, 2, 2), 0.01)])[None]
    assert view_psnr(pred, gt) == pytest.approx((20 + 40) / 2, rel=1e-5)


def test_larm_loss_is_the_papers_weighted_sum_with_the_part_crop_term():
    g = torch.Generator().manual_seed(0)

    def group(v):
        part = torch.zeros(1, v, 1, 8, 8)
        part[..., 2:4, 3:6] = 1
        fg = torch.zeros(1, v, 1, 8, 8)
        fg[..., 1:7, 1:7] = 1
        return {"rgb": torch.rand(1, v, 3, 8, 8, generator=g), "depth": 1 + fg,
                "fg": fg, "part": part}
    truth = {"input": group(2), "target": group(1)}
    pred = {k: {"rgb": torch.rand(1, v["rgb"].shape[1], 3, 8, 8, generator=g),
                "depth": torch.full_like(v["depth"], 1.5),
                "fg": torch.randn(v["fg"].shape, generator=g),
                "part": torch.randn(v["part"].shape, generator=g)} for k, v in truth.items()}
    weights = LossConfig(perceptual=0.0)
    total, terms = larm_loss(pred, truth, weights, (0.5, 3.0))
    both = {k: torch.cat([pred["input"][k], pred["target"][k]], 1) for k in ("fg", "part")}
    gt = {k: torch.cat([truth["input"][k], truth["target"][k]], 1) for k in ("fg", "part")}
    box = torch.zeros_like(gt["part"])
    box[..., 2:4, 3:6] = 1
    crop = balanced_bce(both["part"], gt["part"], box)
    # inside the box every pixel is part: the crop term is the part pixels' mean BCE
    part_px = F.binary_cross_entropy_with_logits(both["part"][..., 2:4, 3:6],
                                                 torch.ones(1, 3, 1, 2, 3))
    assert float(crop) == pytest.approx(float(part_px), rel=1e-5)
    assert float(terms["mse"]) == pytest.approx(
        float(((pred["target"]["rgb"] - truth["target"]["rgb"]) ** 2).mean()), rel=1e-6)
    assert float(terms["depth"]) == pytest.approx(0.5 / 2.5, rel=1e-6)   # |1.5 - 2| on fg
    assert float(terms["part"]) == pytest.approx(
        float(balanced_bce(both["part"], gt["part"]) + crop), rel=1e-6)
    assert float(total) == pytest.approx(float(terms["mse"] + 2 * terms["depth"]
                                               + terms["fg"] + terms["part"]), rel=1e-6)


def vgg_taps(x, state, config, layers):
    """ReLU outputs at `layers` (indices in torchvision's ``features``) of a VGG given
    as a raw features.N state dict, with functional ops only: an independent
    reference for the modules under test."""
    taps, index = [], 0
    for v in config:
        if index > layers[-1]:
            break
        if v == "M":
            x, index = F.max_pool2d(x, 2), index + 1
            continue
        x = F.relu(F.conv2d(x, state[f"features.{index}.weight"],
                            state[f"features.{index}.bias"], padding=1))
        if index + 1 in layers:
            taps.append(x)
        index += 2
    return taps


def vgg_reference(pred, target, state):
    """The perceptual loss from a raw features.N state dict with functional ops only."""
    mean = torch.tensor([0.485, 0.456, 0.406]).view(1, 3, 1, 1)
    std = torch.tensor([0.229, 0.224, 0.225]).view(1, 3, 1, 1)
    a, b = (vgg_taps((x - mean) / std, state, VGG19, CRN_LAYERS) for x in (pred, target))
    return sum(w * (fa - fb).abs().mean() for w, fa, fb in zip(CRN_WEIGHTS, a, b))


def test_perceptual_loads_torchvision_weights_and_matches_a_functional_reference(tmp_path):
    offline = Perceptual()
    assert OFFLINE in offline.name
    g = torch.Generator().manual_seed(3)
    state = {f"features.{k}": v + 0.01 * torch.randn(v.shape, generator=g)
             for k, v in offline.features.state_dict().items()}
    state["classifier.0.weight"] = torch.zeros(2, 2)          # a whole-model file
    path = tmp_path / "vgg19.pth"
    torch.save(state, path)
    loaded = Perceptual(path)
    assert str(path) in loaded.name
    x, y = torch.rand(2, 3, 32, 32, generator=g), torch.rand(2, 3, 32, 32, generator=g)
    assert float(loaded(x, x)) == 0.0
    assert float(loaded(x, y)) == pytest.approx(float(vgg_reference(x, y, state)), rel=1e-4)
    assert abs(float(loaded(x, y)) - float(offline(x, y))) > 1e-4
    torch.save({"features.0.weight": torch.zeros(64, 3, 3, 3)}, tmp_path / "bad.pth")
    with pytest.raises(DataError, match="not VGG-19 weights"):
        Perceptual(tmp_path / "bad.pth")


def larm_reference(pred, target, state):
    """LARM's perceptual term (model/loss_mask.py) from a raw features.N state dict with
    functional ops only: average pooling, taps after pool1..pool4 and relu5_4 weighted
    1, 1/2.6, 1/4.8, 1/3.7, 10/1.5, the pixels' L1, on 0-255 inputs less the mean, / 255."""
    mean = torch.tensor([123.68, 116.779, 103.939]).view(1, 3, 1, 1)
    weights = (1.0, 1 / 2.6, 1 / 4.8, 1 / 3.7, 10 / 1.5)

    def taps(x):
        out, index = [], 0
        for v in VGG19:
            if v == "M":
                x, index = F.avg_pool2d(x, 2), index + 1
                if len(out) < 4:
                    out.append(x)
                continue
            x = F.relu(F.conv2d(x, state[f"features.{index}.weight"],
                                state[f"features.{index}.bias"], padding=1))
            index += 2
            if index == 36:                      # relu5_4
                out.append(x)
                return out
    a, b = pred * 255 - mean, target * 255 - mean
    terms = sum(w * (fa - fb).abs().mean() for w, fa, fb in zip(weights, taps(a), taps(b)))
    return (terms + (a - b).abs().mean()) / 255


def test_larms_perceptual_network_reads_matconvnet_weights_and_matches_its_formula(tmp_path):
    """`loss.perceptual_net = "larm"`: LARM's VGG-19 (average pooling) on the weights of
    a MatConvNet .mat file equals LARM's term written out; a torchvision file on that
    network is named as mapped onto it; a .mat of another network is refused."""
    from helpers import matconvnet_file
    offline = Perceptual(net="larm")
    assert OFFLINE in offline.name and "LARM" in offline.name
    g = torch.Generator().manual_seed(5)
    for m in offline.features:
        if isinstance(m, torch.nn.Conv2d):
            m.weight.data.add_(0.01 * torch.randn(m.weight.shape, generator=g))
            m.bias.data.normal_(0, 0.05, generator=g)
    path = tmp_path / "imagenet-vgg-verydeep-19.mat"
    matconvnet_file(path, offline.features)
    loaded = Perceptual(path, net="larm")
    assert "MatConvNet" in loaded.name and str(path) in loaded.name
    state = {f"features.{k}": v for k, v in offline.features.state_dict().items()}
    x, y = torch.rand(2, 3, 32, 32, generator=g), torch.rand(2, 3, 32, 32, generator=g)
    assert float(loaded(x, x)) == 0.0
    expected = float(larm_reference(x, y, state))
    assert float(loaded(x, y)) == pytest.approx(expected, rel=1e-5)
    crn = Perceptual(net="crn")                  # the other network: another number
    assert abs(float(crn(x, y)) - expected) > 1e-3 * expected
    torch.save(state, tmp_path / "vgg19.pth")
    assert "mapped onto it" in Perceptual(tmp_path / "vgg19.pth", net="larm").name
    matconvnet_file(tmp_path / "vgg16.mat", vgg_features(VGG16, 30))
    with pytest.raises(DataError, match="vgg16.mat: not MatConvNet VGG-19 weights"):
        Perceptual(tmp_path / "vgg16.mat", net="larm")
    (tmp_path / "junk.mat").write_bytes(b"MATLAB 5.0 no" * 20)
    with pytest.raises(DataError, match="junk.mat: not MatConvNet VGG-19 weights"):
        Perceptual(tmp_path / "junk.mat", net="larm")
    with pytest.raises(DataError, match="perceptual network 'vgg'"):
        Perceptual(net="vgg")
    from artgen.larm.config import PERCEPTUAL_NETS
    from artgen.larm.perceptual import NETWORKS
    assert set(PERCEPTUAL_NETS) == set(NETWORKS)     # what a config may name is built


# -- stages ----------------------------------------------------------------------------
def test_grow_from_pretraining_keeps_the_rgb_prediction():
    torch.manual_seed(0)
    pre = LARM(ModelConfig(**TINY, aux_heads=False, joint_state=False)).eval()
    full = LARM(ModelConfig(**TINY)).eval()
    grown = checkpoint.grow(full, pre.state_dict())
    assert set(grown) == {"input_tokenizer.weight", "target_tokenizer.weight", "head.weight"}
    inputs, targets = views(v=6), views(v=2, rgb=False, seed=1)
    torch.testing.assert_close(full(inputs, targets)["target"]["rgb"],
                               pre(inputs, targets)["target"]["rgb"])
    p2 = 64
    assert torch.equal(full.head.weight[3 * p2:], pre.head.weight)    # depth/fg/part <- RGB
    assert torch.equal(full.input_tokenizer.weight[:, -1], torch.zeros(32))
    with pytest.raises(DataError, match="cannot be grown"):
        checkpoint.grow(LARM(ModelConfig(width=64, layers=2, heads=4)), pre.state_dict())


def test_config_errors_name_the_field():
    with pytest.raises(SpecError, match="model.heads"):
        parse_config({"model": {"width": 30, "heads": 4}})
    with pytest.raises(SpecError, match="model.state_encoding"):
        parse_config({"model": {"state_encoding": "fourier"}})
    with pytest.raises(SpecError, match="data.size"):
        parse_config({"data": {"size": 60}})
    with pytest.raises(SpecError, match="optim.lr"):
        parse_config({"optim": {"lr": "fast"}})
    for name in ("larm_tiny", "larm_pretrain", "larm_paper"):
        parse_config(tomllib.loads((REPO / "configs" / f"{name}.toml").read_text()))


# -- training --------------------------------------------------------------------------
@pytest.mark.slow
def test_tiny_model_raises_target_psnr_by_8_db(build, tmp_path):
    from artgen.larm.train import Trainer
    # the perceptual term costs 5x the tiny model's step on a CPU; it is covered by the
    # resume test and its own tests
    config = train_config(build, data={"targets": 4}, loss={"perceptual": 0.0},
                          optim={"steps": 250}, log={"every": 50})
    trainer = Trainer(config, tmp_path / "run")
    batch = next(trainer.batches())
    trainer.epoch, trainer.consumed = 0, 0
    before = trainer.heldout_psnr(batch)
    trainer.run()
    after = trainer.heldout_psnr(batch)
    print(f"target PSNR {before:.2f} -> {after:.2f} dB")
    assert after - before >= 8.0, (before, after)
    lines = [json.loads(x) for x in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in lines] == [50, 100, 150, 200, 250]
    assert lines[-1]["loss"] < lines[0]["loss"]


def test_resume_reproduces_the_next_steps_exactly(build, tmp_path):
    from artgen.larm.train import Trainer
    config = train_config(build, data={"keys": []}, optim={"steps": 6},
                          log={"checkpoint_every": 3, "keep_checkpoints": 5, "samples_every": 3})
    first = Trainer(config, tmp_path / "a")
    losses = {r["step"]: r["loss"] for r in first.run()}
    run = json.loads((tmp_path / "a" / "run.json").read_text())
    assert OFFLINE in run["perceptual"] and run["world_size"] == 1
    assert (tmp_path / "a" / "samples" / "step_00000003.png").is_file()
    # a crash after step 3's checkpoint: the copy keeps it, its log runs to step 6
    shutil.copytree(tmp_path / "a", tmp_path / "b")
    (tmp_path / "b" / "checkpoints" / "step_00000006.pt").unlink()
    second = Trainer(config, tmp_path / "b")
    assert second.step == 3
    again = {r["step"]: r["loss"] for r in second.run()}
    assert again == {s: losses[s] for s in (4, 5, 6)}
    steps = [json.loads(x)["step"] for x in (tmp_path / "b" / "metrics.jsonl").read_text().splitlines()]
    assert steps == [1, 2, 3, 4, 5, 6]          # the log was cut back to step 3, then resumed
    changed = train_config(build, model={"width": 64})
    with pytest.raises(UsageError, match="another model config"):
        Trainer(changed, tmp_path / "b")


def _ddp_rank(rank, config, out, init, result):
    os.environ.update(RANK=str(rank), WORLD_SIZE="2", LOCAL_RANK=str(rank))
    torch.distributed.init_process_group("gloo", init_method=init, rank=rank, world_size=2)
    from artgen.larm.train import Trainer
    trainer = Trainer(config, out)
    keys = []
    for batch in trainer.batches():
        keys += batch["key"]
        trainer.train_step(batch)
        if trainer.step == 2:
            break
    flat = torch.cat([p.detach().flatten() for p in trainer.model.parameters()])
    torch.save({"params": flat, "keys": keys}, f"{result}.{rank}")
    torch.distributed.destroy_process_group()


@pytest.mark.slow
def test_ddp_ranks_read_different_samples_and_stay_in_step(build, tmp_path):
    import torch.multiprocessing as mp
    config = train_config(build, data={"keys": []}, loss={"perceptual": 0.0})
    init = f"file://{tmp_path / 'init'}"
    mp.spawn(_ddp_rank, args=(config, tmp_path / "run", init, str(tmp_path / "r")), nprocs=2)
    a, b = (torch.load(tmp_path / f"r.{i}") for i in (0, 1))
    # identical up to float summation order in gloo's all-reduce
    torch.testing.assert_close(a["params"], b["params"], rtol=0, atol=1e-6)
    assert not set(a["keys"]) & set(b["keys"])


# -- CLI and inference -----------------------------------------------------------------
@pytest.mark.slow
def test_cli_trains_then_infers_from_a_build_and_from_posed_images(build, tmp_path):
    from PIL import Image

    from artgen.cli.main import main
    from artgen.larm.infer import Predictor, inputs_from_build, inputs_from_folder
    config = tmp_path / "tiny.toml"
    config.write_text((REPO / "configs" / "larm_tiny.toml").read_text())
    assert main(["larm", "train", str(config), "--build", str(build), "--out",
                 str(tmp_path / "run"), "--steps", "3", "--no-progress"]) == 0
    ckpt = tmp_path / "run" / "checkpoints" / "step_00000003.pt"
    assert ckpt.is_file()
    out = tmp_path / "pred"
    assert main(["larm", "infer", str(ckpt), "--build", str(build), "--key", KEY,
                 "--view", "9", "--sweep", "4", "--orbit", "3", "--out", str(out)]) == 0
    assert {"rgb.png", "depth.exr", "fg.png", "part.png", "preview.png", "sweep.gif",
            "orbit.gif"} <= {p.name for p in out.iterdir()}
    assert Image.open(out / "sweep.gif").n_frames == 4
    assert len(list((out / "orbit").glob("*.png"))) == 3
    # the same inputs written as a folder of posed images predict the same view
    given = inputs_from_build(build, KEY)
    folder = tmp_path / "posed"
    folder.mkdir()
    records = []
    for i, (rgb, cam, q) in enumerate(zip(given.rgb, given.cameras, given.q)):
        Image.fromarray(rgb.permute(1, 2, 0).numpy()).save(folder / f"{i}.png")
        records.append({"image": f"{i}.png", "c2w": cam.c2w.tolist(),
                        "fxfycxcy": cam.fxfycxcy, "q": q})
    (folder / "cameras.json").write_text(json.dumps({"views": records}))
    predictor = Predictor(ckpt, "cpu")
    target = given.sample["cameras"][9]
    a = predictor(given, [target], [0.3])[0]
    b = predictor(inputs_from_folder(folder), [target], [0.3])[0]
    assert np.abs(a["rgb"].astype(int) - b["rgb"]).max() <= 1
    (folder / "cameras.json").write_text(json.dumps({"views": [{"image": "0.png"}]}))
    with pytest.raises(DataError, match=r"cameras.json: views\[0\]"):
        inputs_from_folder(folder)


@pytest.fixture(scope="module")
def paired(tmp_path_factory):
    return shared_build(tmp_path_factory, "paired")


def paired_key(build) -> str:
    from artgen.shards.folder import BuildFolder
    return BuildFolder(build).index()[0].key


class Oracle:
    """A predictor that answers every target with the stored truth of its camera at
    the stored state nearest to the asked q (ties to the lower): exact at a stored
    state, and rendering the state as well as the build's states allow elsewhere."""
    state = {"config": {"data": {"size": 64}, "model": {"aux_heads": True}}}

    def __call__(self, given, cameras, qs):
        every = given.sample
        out = []
        for cam, q in zip(cameras, qs):
            seen = [i for i, c in enumerate(every["cameras"]) if np.allclose(c.c2w, cam.c2w)]
            i = min(seen, key=lambda i: (abs(float(every["q"][i]) - q), float(every["q"][i])))
            fg, part = every["fg"][i, 0].numpy(), every["part"][i, 0].numpy()
            out.append({"rgb": every["rgb"][i].permute(1, 2, 0).numpy(),
                        "depth": every["depth"][i, 0].numpy() * fg, "fg": fg.astype(np.float32),
                        "part": part.astype(np.float32), "fg_mask": fg, "part_mask": part})
        return out


class Inflated(Oracle):
    """The truth's masks as a balanced-BCE head gives them: part 0.9, the rest of the
    foreground 0.72 (so 0.5 takes the whole object as part), background 0.1."""

    def __call__(self, given, cameras, qs):
        out = super().__call__(given, cameras, qs)
        for item in out:
            item["part"] = np.where(item["part_mask"], 0.9, np.where(item["fg_mask"], 0.72, 0.1))
            item["fg"] = np.where(item["fg_mask"], 0.97, 0.1)
        return out


def test_calibration_finds_the_threshold_that_separates_an_inflated_part(paired):
    from artgen.scoring.calibrate import GRID, fit_thresholds
    fitted = fit_thresholds(Inflated(), paired, "train", samples=1)
    assert fitted["views"] == 34 and fitted["samples"] == 1
    assert 0.72 < fitted["part"] < 0.9 and 0.1 <= fitted["fg"] < 0.97
    part = fitted["iou"]["part"]
    assert max(part) == 1.0 == max(fitted["iou"]["fg"])
    at_half = part[GRID.index(0.5)]               # the whole object taken as part
    assert 0.05 < at_half < 0.6
    assert part[-1] == 0.0                        # nothing above 0.95: an empty mask


def test_heldout_scores_every_non_input_view_in_its_group(paired):
    from artgen.shards.folder import BuildFolder
    from artgen.scoring.baselines import MEAN, NEAREST, SILHOUETTE, nearest_input
    from artgen.scoring.heldout import score_models, sample_views
    result = score_models({"oracle": Oracle()}, str(paired), "train", samples=1)
    meta = BuildFolder(paired).sample(BuildFolder(paired).index()[0].key)[0]
    qs = [v["q"] for v in meta["views"]]
    ends = sum(q in (0.0, 1.0) for q in qs)
    groups = result["groups"]
    assert groups["input_state"]["targets"] == ends - 6 == 10
    assert groups["intermediate"]["targets"] == len(qs) - ends == 24
    for g in groups.values():
        assert g["oracle"] == {"psnr": 100.0, "part_psnr": 100.0, "fg_psnr": 100.0,
                               "ssim": pytest.approx(1.0), "fg_ssim": pytest.approx(1.0),
                               "depth_err": 0.0, "fg_iou": 1.0, "part_iou": 1.0}
        assert 10 < g[NEAREST]["psnr"] < 40 and g[NEAREST]["fg_iou"] < 1
        # the silhouette oracle's mask is the truth's, its colour the inputs' mean
        assert g[SILHOUETTE]["fg_iou"] == 1.0 and g[SILHOUETTE]["fg_psnr"] < 30
        assert g[MEAN]["fg_iou"] < 1 and g[MEAN]["psnr"] < g[SILHOUETTE]["psnr"]
        # every depth is an object depth: the nearest view's holes are filled, so it
        # scores inside the object as the mean image's flat depth does, not as 0 would
        assert g[NEAREST]["depth_err"] < 0.5 and g[MEAN]["depth_err"] < 0.5
    # the baseline takes an input of the target's own camera where one is at its state
    given, targets = sample_views(str(paired), meta["key"])
    camera_of = [v["camera_index"] for v in meta["views"]]
    inputs = given.sample["inputs"]
    same = 0
    for t in targets:
        state = 0.0 if t.q <= 0.5 else 1.0
        own = [i for i in inputs if camera_of[i] == camera_of[t.view] and qs[i] == state]
        if own:
            assert nearest_input(given, t) == own[0]
            same += 1
    assert same >= 3


def test_part_psnr_sees_a_wrong_state_that_whole_image_psnr_averages_away(paired):
    from artgen.shards.folder import BuildFolder
    from artgen.scoring.heldout import score_models, format_table, sample_views, scores

    class Frozen(Oracle):          # the truth at q = 0, whatever q is asked
        def __call__(self, given, cameras, qs):
            return super().__call__(given, cameras, [0.0] * len(qs))

    between = score_models({"frozen": Frozen()}, str(paired), "train", samples=1)[
        "groups"]["intermediate"]["frozen"]
    # right everywhere but where the part has moved: a few dB off over the whole image,
    # much more on the part's own pixels
    assert between["part_psnr"] < between["psnr"] - 5, between
    # a target whose part is hidden has no part PSNR, and a group of such has none
    _, targets = sample_views(str(paired), BuildFolder(paired).index()[0].key)
    t = targets[0]
    t.part[:] = False
    assert math.isnan(scores(t.rgb, t.depth, t.fg, t.part, t)["part_psnr"])
    table = {"build": "b", "split": "test", "samples": 1, "groups": {"intermediate": {
        "targets": 1, "m": {"psnr": 20.0, "part_psnr": None, "ssim": 0.5, "depth_err": 0.1,
                            "fg_iou": 0.5, "part_iou": 0.5}}}}
    assert "        -" in format_table(table).splitlines()[-1]


def test_the_counterfactual_test_tells_a_model_that_renders_q_from_one_that_ignores_it(
        paired):
    from artgen.scoring.counterfactual import (
        Counterfactual,
        format_counterfactual,
        recovered_error,
    )
    from artgen.scoring.heldout import score_models, sample_views
    from artgen.shards.folder import BuildFolder

    class Frozen(Oracle):
        def __call__(self, given, cameras, qs):
            return super().__call__(given, cameras, [0.0] * len(qs))
    grid = np.linspace(0, 1, 11)
    assert recovered_error(np.array([3.0, 1.0, 1.0, 2.0]), np.array([0, 0.2, 0.4, 0.6]),
                           0.25) == pytest.approx(0.1)      # a tie: the mean of 0.05, 0.15
    result = score_models({"oracle": Oracle(), "frozen": Frozen()}, str(paired), "train")
    cf = result["counterfactual"]
    near, frozen = cf["oracle"], cf["frozen"]
    assert near["targets"] == frozen["targets"] == result["groups"]["intermediate"]["targets"]
    # blind to q: every grid q ties, so q is found at chance and nothing drops
    assert frozen["q_error"] == pytest.approx(frozen["q_chance"]) and frozen["q_gain"] == 0
    assert frozen["part_iou_drop"] == pytest.approx(0, abs=1e-12)
    # the truth at the true q: exact there, worse at q 0.25 or more away, q found to
    # within the grid's spacing (the build's 5 states are all it can show)
    assert near["part_iou_true"] == 1.0 and near["part_iou_drop"] > 0.2
    assert near["part_psnr_true"] == 100.0 and near["part_psnr_drop"] > 10
    assert near["q_error"] < 0.1 < near["q_chance"] - 0.15
    # by hand, for one sample's targets at q = 0.5: the grid's 0.4, 0.5 and 0.6 all show
    # the stored q = 0.5 and tie, |q_hat - q| = (0.1 + 0 + 0.1) / 3
    given, targets = sample_views(str(paired), BuildFolder(paired).index()[0].key)
    one, half = Counterfactual({"oracle": Oracle()}, grid), [t for t in targets if t.q == 0.5]
    one.add(given, half, {"oracle": Oracle()(given, [t.camera for t in half],
                                              [t.q for t in half])})
    assert one.result()["oracle"]["q_error"] == pytest.approx(0.2 / 3)
    assert "q_chance" in format_counterfactual(cf) and "frozen" in format_counterfactual(cf)


def test_paired_difference_is_the_tables_difference_with_an_error_clustered_by_object(
        paired):
    from artgen.scoring.baselines import BASELINES
    from artgen.scoring.heldout import score_models, format_paired, paired_difference

    # two objects, two targets each: differences 1, 1 and 3, 3 -> 2 ± 1 (the standard
    # error of the mean of two object means 1 and 3)
    r = paired_difference([1, 1, 3, 3], [0, 0, 0, 0], ["a", "a", "b", "b"])
    assert r == {"diff": 2.0, "se": pytest.approx(1.0), "objects": 2}
    # more targets of the same objects are not more evidence: the error stays
    r10 = paired_difference([1] * 10 + [3] * 10, [0] * 20, ["a"] * 10 + ["b"] * 10)
    assert r10["diff"] == 2.0 and r10["se"] == pytest.approx(1.0)
    # NaN (a hidden part) is left out; one object has no spread to measure
    r = paired_difference([1, math.nan, 2], [0, 0, 0], ["a", "a", "a"])
    assert r["diff"] == 1.5 and math.isnan(r["se"]) and r["objects"] == 1
    assert paired_difference([math.nan], [0.0], ["a"]) is None

    class Frozen(Oracle):          # the truth at q = 0, whatever q is asked
        def __call__(self, given, cameras, qs):
            return super().__call__(given, cameras, [0.0] * len(qs))
    result = score_models({"oracle": Oracle(), "frozen": Frozen()}, str(paired), "train")
    groups, by = result["groups"]["intermediate"], result["paired"]["intermediate"]
    assert list(by) == ["oracle - frozen", *(f"{a} - {b}" for a in ("oracle", "frozen")
                                             for b in BASELINES)]
    for pair, row in by.items():
        a, b = pair.split(" - ")
        for m, cell in row.items():
            assert cell["diff"] == pytest.approx(groups[a][m] - groups[b][m])
    cell = by["oracle - frozen"]["psnr"]      # the fixture's one object: no error to give
    assert cell["diff"] > 5 and cell["objects"] == 1 and math.isnan(cell["se"])
    assert "oracle - frozen" in format_paired(result)


def test_state_response_of_the_truth_of_a_frozen_and_of_a_reversed_object(paired):
    from artgen.shards.folder import BuildFolder
    from artgen.scoring.measures import paired_scores
    from artgen.scoring.response import StateResponse

    class Frozen(Oracle):          # the truth at q = 0, whatever q is asked
        def __call__(self, given, cameras, qs):
            return super().__call__(given, cameras, [0.0] * len(qs))

    class Reversed(Oracle):        # the truth at 1 - q
        def __call__(self, given, cameras, qs):
            return super().__call__(given, cameras, [1.0 - q for q in qs])
    keys = [e.key for e in BuildFolder(paired).index()]
    models = {"oracle": Oracle(), "frozen": Frozen(), "reversed": Reversed()}
    r = paired_scores(models, str(paired), keys, measures=[StateResponse])["state_response"]
    assert r["cameras"] >= 2 and 0.01 < r["moved_share"] < 0.5
    assert r["oracle"]["response"] == pytest.approx(1) == r["oracle"]["agreement"]
    assert r["oracle"]["still"] < 0.01
    assert r["frozen"] == {"response": 0.0, "agreement": 0.0, "still": 0.0}
    assert r["reversed"]["response"] == pytest.approx(1)
    assert r["reversed"]["agreement"] == pytest.approx(-1)


def test_region_masks_count_foreground_at_any_state_and_colour_change_as_swept():
    from artgen.scoring.regions import region_masks
    rgb = np.zeros((2, 1, 4, 3))                 # 2 states of a 1x4 image
    fg = np.zeros((2, 1, 4), bool)
    rgb[1, 0, 0] = 0.5                           # pixel 0 changes colour: swept
    fg[0, 0, 1] = True                           # pixel 1 is object at state 0 only
    fg[:, 0, 2] = True                           # pixel 2 is object at both
    rgb[1, 0, 3] = 0.05                          # pixel 3 moves under the threshold
    swept, still, background = region_masks(rgb, fg, moved_at=0.1)
    assert swept[0].tolist() == [True, False, False, False]
    assert still[0].tolist() == [False, True, True, False]
    assert background[0].tolist() == [False, False, False, True]
    # a leading camera axis reduces the same way
    assert (region_masks(rgb[None], fg[None])[1] == still[None]).all()


def test_region_psnr_puts_a_frozen_objects_error_where_the_part_sweeps(paired):
    from artgen.shards.folder import BuildFolder
    from artgen.scoring.measures import paired_scores
    from artgen.scoring.regions import RegionPSNR, format_regions

    class Frozen(Oracle):          # the truth at q = 0, whatever q is asked
        def __call__(self, given, cameras, qs):
            return super().__call__(given, cameras, [0.0] * len(qs))

    class Snapping(Oracle):        # the truth at the input state nearest to q
        def __call__(self, given, cameras, qs):
            return super().__call__(given, cameras, [float(q >= 0.5) for q in qs])
    keys = [e.key for e in BuildFolder(paired).index()]
    models = {"oracle": Oracle(), "frozen": Frozen(), "snapping": Snapping()}
    r = paired_scores(models, str(paired), keys, measures=[RegionPSNR])["regions"]
    assert r["cameras"] >= 2 and r["states"] == [0.0, 0.25, 0.5, 0.75, 1.0]
    assert sum(r["share"].values()) == pytest.approx(1)
    assert 0.01 < r["share"]["swept"] < 0.5 and r["share"]["background"] > 0.3
    for label in models:
        for group in ("input_state", "intermediate"):
            row = r[label][group]
            if label == "oracle" or (label, group) == ("snapping", "input_state"):
                assert min(row.values()) == pytest.approx(100)     # the floor: no error
                continue
            # outside the swept pixels no channel moves by more than 0.1: >= 20 dB
            assert row["still_fg"] >= 20 and row["background"] >= 20
            assert row["swept"] < 20 and row["swept"] < row["still_fg"] - 10
    lines = format_regions(r).splitlines()
    assert "still_fg" in lines[1] and len(lines) == 2 + 3 * 2     # 3 models x 2 groups


def test_larm_test_caps_targets_shows_progress_and_stops_at_its_budget(paired, tmp_path,
                                                                       capsys, monkeypatch):
    """A released-size model takes minutes a target on a CPU: `--targets` caps each
    sample's targets (spread over its views), the bar counts predictions as they are
    made with the time left, and `--max-minutes` stops before the next prediction, the
    samples finished whole scored and the stop recorded."""
    from artgen.cli.main import main
    from artgen.larm.train import Trainer
    from artgen.scoring import heldout
    config = train_config(paired, data={"keys": []}, loss={"perceptual": 0.0},
                          optim={"steps": 1})
    Trainer(config, tmp_path / "tiny").run()
    ckpt = str(tmp_path / "tiny" / "checkpoints" / "step_00000001.pt")
    out = tmp_path / "capped"
    assert main(["larm", "test", ckpt, "--build", str(paired), "--split", "train",
                 "--targets", "3", "--grid", "2", "--grid-targets", "1", "--samples", "2",
                 "--out", str(out)]) == 0
    captured = capsys.readouterr()
    result = json.loads((out / "heldout.json").read_text())
    assert result["caps"] == {"targets_per_sample": 3, "grid": 2, "counterfactual_targets": 1,
                              "max_minutes": None, "samples_planned": 2}
    assert result["stopped"] is None and result["samples"] == 2
    targets = sum(g["targets"] for g in result["groups"].values())
    assert targets == 2 * 3                                  # 3 of each sample's views
    # the bar: every prediction counted (3 targets + 1 counterfactual target x 2 q)
    assert "larm test" in captured.err and "10/10" in captured.err
    assert "3 targets each" in captured.out
    # a budget that runs out while the second sample is read (a clock of the test's
    # own: an hour passes there): one sample scored, the stop said
    from artgen.larm.infer import Predictor
    now, real, reads = [0.0], heldout.sample_views, []

    def reading(*args, **kw):
        reads.append(1)
        if len(reads) == 2:
            now[0] += 3600.0
        return real(*args, **kw)
    monkeypatch.setattr(heldout.time, "monotonic", lambda: now[0])
    monkeypatch.setattr(heldout, "sample_views", reading)
    result = heldout.score_models({"tiny": Predictor(ckpt)}, str(paired), "train", samples=2,
                                  targets_per_sample=2, grid=(0.0, 1.0), max_minutes=30)
    assert result["samples"] == 1 and "ran out after 1 of 2 samples" in result["stopped"]
    assert sum(g["targets"] for g in result["groups"].values()) == 2
    cf = result["counterfactual"]["tiny"]["targets"]
    assert cf <= 2                                           # the first sample's alone
    reads[:] = [1]                            # the first sample's reading takes the hour
    with pytest.raises(DataError, match="no sample was scored within --max-minutes"):
        heldout.score_models({"tiny": Predictor(ckpt)}, str(paired), "train", samples=1,
                             max_minutes=30)


def test_larm_test_cli_prints_the_table_writes_json_and_strips(paired, tmp_path, capsys):
    from PIL import Image

    from artgen.cli.main import main
    from artgen.larm.train import Trainer
    config = train_config(paired, data={"keys": []}, loss={"perceptual": 0.0},
                          optim={"steps": 2})
    Trainer(config, tmp_path / "tiny").run()
    ckpt = str(tmp_path / "tiny" / "checkpoints" / "step_00000002.pt")
    out = tmp_path / "test"
    assert main(["larm", "test", ckpt, ckpt, "--build", str(paired), "--split", "train",
                 "--strips", "1", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "intermediate" in printed and "nearest input" in printed and "tiny-2" in printed
    assert "state response" in printed
    result = json.loads((out / "heldout.json").read_text())
    rows = result["groups"]["intermediate"]
    assert set(rows) == {"targets", "tiny", "tiny-2", "nearest input", "inputs' mean",
                         "true silhouette"}
    assert "counterfactual state" in printed
    assert result["counterfactual"]["tiny"]["targets"] == rows["targets"]
    assert rows["tiny"] == rows["tiny-2"]            # the same checkpoint twice
    assert result["checkpoints"]["tiny"]["step"] == 2
    assert result["state_response"]["tiny"] == result["state_response"]["tiny-2"]
    strip = Image.open(next((out / "strips").glob("*.png")))
    # inputs, a 14 px line of the states, then RGB and masks of two models and the truth:
    # 7 rows of 64 px, 6 inputs wide
    assert strip.size == (96 + 6 * 64, 14 + 7 * 64)
    sheet = np.asarray(strip)[:, 96:]
    assert (sheet[:64] == 40).all(-1).mean() < 0.5          # the inputs, on top
    assert (sheet[64:78] == 40).all(-1).mean() > 0.8        # the titles' dark band
    assert main(["larm", "test", ckpt, "--build", str(paired), "--out", str(tmp_path / "x")]) == 2
    assert "no samples in split 'test'" in capsys.readouterr().err
    run = str(tmp_path / "tiny")
    assert main(["larm", "curves", run, run, "--out", str(tmp_path / "c.png")]) == 0
    assert "curves of 2 runs" in capsys.readouterr().out
    assert Image.open(tmp_path / "c.png").size[0] > 500
    assert main(["larm", "curves", str(out), "--out", str(tmp_path / "d.png")]) == 2
    assert "no metrics.jsonl" in capsys.readouterr().err


def test_calibrate_cli_stores_thresholds_that_the_predictor_uses(paired, tmp_path, capsys):
    from artgen.cli.main import main
    from artgen.imageio import read_exr
    from artgen.larm.infer import Predictor, inputs_from_build, write_prediction
    from artgen.larm.train import Trainer
    config = train_config(paired, data={"keys": []}, loss={"perceptual": 0.0},
                          optim={"steps": 2})
    Trainer(config, tmp_path / "tiny").run()
    ckpt = tmp_path / "tiny" / "checkpoints" / "step_00000002.pt"
    out = tmp_path / "calibrated.pt"
    assert main(["larm", "calibrate", str(ckpt), "--build", str(paired), "--samples", "1",
                 "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "chosen: fg" in printed and "34 views of 1 samples" in printed
    stored = checkpoint.load(out)["thresholds"]     # the checksum covers them
    assert stored["split"] == "train" and stored["build"] == str(paired)
    plain, calibrated = Predictor(ckpt, "cpu"), Predictor(out, "cpu")
    assert plain.thresholds == {"fg": 0.5, "part": 0.5}
    assert calibrated.thresholds == {"fg": stored["fg"], "part": stored["part"]}
    given = inputs_from_build(paired, paired_key(paired), size=64)
    item = calibrated(given, given.cameras[:1], given.q[:1])[0]
    for name in ("fg", "part"):
        assert (item[f"{name}_mask"] == (item[name] > stored[name])).all()
    lo, hi = calibrated.model.config.depth_range
    assert ((item["depth"] >= lo) & (item["depth"] <= hi)).all()   # the head's, everywhere
    write_prediction(item, tmp_path / "pred")                        # 0 off the mask on disk
    written = read_exr(str(tmp_path / "pred" / "depth.exr"))["Y"]
    np.testing.assert_array_equal(written, np.where(item["fg_mask"], item["depth"], 0))
    assert main(["larm", "test", str(out), "--build", str(paired), "--split", "train",
                 "--samples", "1", "--out", str(tmp_path / "t")]) == 0
    result = json.loads((tmp_path / "t" / "heldout.json").read_text())
    assert result["checkpoints"]["calibrated"]["thresholds"] == calibrated.thresholds
    assert main(["larm", "calibrate", str(ckpt), "--build", str(paired), "--split",
                 "test"]) == 2
    assert "no samples in split 'test' to calibrate on" in capsys.readouterr().err
    rgb_only = train_config(paired, data={"keys": []}, model={"aux_heads": False},
                            loss={"perceptual": 0.0}, optim={"steps": 1})
    Trainer(rgb_only, tmp_path / "rgb").run()
    assert main(["larm", "calibrate", str(tmp_path / "rgb" / "checkpoints" /
                 "step_00000001.pt"), "--build", str(paired)]) == 2
    assert "no foreground and part heads" in capsys.readouterr().err


def test_running_mean_of_a_log():
    from artgen.scoring.curves import running_mean
    assert running_mean([1, 3, 5, 7], 2).tolist() == [1, 2, 4, 6]
    assert running_mean([4, 2], 1).tolist() == [4, 2]


@pytest.mark.slow
def test_static_pretraining_then_articulated_finetuning_from_its_checkpoint(build, tmp_path):
    """The paper's two stages: RGB-only on static samples, then grown into the full model."""
    from artgen.larm.batch import prepare
    from artgen.larm.train import Trainer
    table = tomllib.loads((REPO / "asset_specs" / "static_demo.toml").read_text())
    table["objects"]["specs"] = ["refrigerator", "safe"]
    table["variants"]["per_joint"] = 1
    table["plan"] = {"views": 6, "camera": {"width": 32, "height": 32}}
    table["split"] = {"test_share": 0.0}
    static = tmp_path / "static"
    Build(parse_recipe(table, "static_demo.toml"), static).run(workers=1, progress=False)
    pre = train_config(static, model={"aux_heads": False, "joint_state": False},
                       data={"mode": "pretrain", "inputs": 3, "targets": 2, "size": 32,
                             "keys": []},
                       loss={"depth": 0.0, "fg": 0.0, "part": 0.0, "perceptual_from": 2},
                       optim={"steps": 3})
    records = Trainer(pre, tmp_path / "pre").run()
    assert set(records[-1]) >= {"mse", "perceptual"} and "depth" not in records[-1]
    assert "perceptual" not in records[1]              # steps 1 and 2 before perceptual_from
    ckpt = tmp_path / "pre" / "checkpoints" / "step_00000003.pt"
    finetune = Trainer(train_config(build, data={"size": 32}), tmp_path / "ft",
                       init_from=str(ckpt))
    old, _ = checkpoint.load_model(ckpt)
    inputs, targets, _ = prepare(next(finetune.batches()), finetune.n_inputs, "cpu")
    finetune.model.eval()
    with torch.no_grad():
        torch.testing.assert_close(finetune.model(inputs, targets)["target"]["rgb"],
                                   old(inputs, targets)["target"]["rgb"])
    assert {"depth", "fg", "part"} <= set(finetune.run(2)[-1])


def test_lpips_from_weight_files_matches_the_formula(tmp_path):
    from helpers import lpips_files

    from artgen.larm.perceptual import VGG16
    from artgen.recon.lpips import LPIPS
    state, backbone, linear = lpips_files(tmp_path)
    metric = LPIPS(backbone, linear)
    g = torch.Generator().manual_seed(0)
    x, y = torch.rand(2, 3, 32, 32, generator=g), torch.rand(2, 3, 32, 32, generator=g)
    assert torch.equal(metric(x, x), torch.zeros(2))
    lins = torch.load(linear)
    shift = torch.tensor([-0.030, -0.088, -0.188]).view(1, 3, 1, 1)
    scale = torch.tensor([0.458, 0.448, 0.450]).view(1, 3, 1, 1)
    a, b = (vgg_taps((z * 2 - 1 - shift) / scale, state, VGG16, LPIPS_LAYERS) for z in (x, y))
    expected = torch.zeros(2)
    for k, (fa, fb) in enumerate(zip(a, b)):
        na = fa / (fa.norm(dim=1, keepdim=True) + 1e-10)
        nb = fb / (fb.norm(dim=1, keepdim=True) + 1e-10)
        wl = lins[f"lin{k}.model.1.weight"].view(1, -1, 1, 1)
        expected += ((na - nb) ** 2 * wl).sum(1).mean((1, 2))
    torch.testing.assert_close(metric(x, y), expected, rtol=1e-4, atol=1e-6)
    torch.save({"lin0.model.1.weight": torch.zeros(1, 64, 1, 1)}, tmp_path / "short.pth")
    with pytest.raises(DataError, match="not LPIPS v0.1"):
        LPIPS(backbone, tmp_path / "short.pth")
    with pytest.raises(DataError, match="not VGG-16 weights"):
        LPIPS(linear, linear)


def test_tables_name_every_source_in_full_and_keep_their_columns_aligned():
    from artgen.scoring.heldout import METRICS, format_table
    from artgen.scoring.response import format_response
    row = {m: 0.5 for m in METRICS}
    names = ["memorised_model", "memorised_model_3000", "nearest input"]
    table = format_table({"build": "b", "split": "test", "samples": 1, "groups": {
        "intermediate": {"targets": 3, **{n: row for n in names}}}})
    response = format_response({"cameras": 2, "moved_share": 0.1, **{
        n: {"response": 0.1, "agreement": 0.5, "still": 0.0} for n in names[:2]}})
    for text in (table, response):
        lines = text.splitlines()[1:]
        for n in names[:2]:
            assert sum(f" {n} " in f" {line} " for line in lines) == 1
        assert len({len(line) for line in lines}) == 1          # one width for every row


def test_strip_labels_are_drawn_in_full_left_of_their_rows():
    from artgen.pictures import label_rows
    row = np.full((32, 64, 3), 200, np.uint8)
    names = ["model", "memorised_nostate_8000_seed1 parts"]   # 16+ characters were cut
    sheet = label_rows({n: row for n in names}, column_width=64)
    label_width = sheet.shape[1] - 64
    assert label_width > 96                                   # widened for the long name
    assert (sheet[:, label_width:] == 200).all()              # the rows, after the labels
    ink = np.flatnonzero((sheet[32:, :label_width] > 100).any(-1).any(0))
    short = np.flatnonzero((sheet[:32, :label_width] > 100).any(-1).any(0))
    assert ink.max() > 4 * short.max()                        # the long name is drawn whole
    assert label_rows({"model": row}).shape[1] == 96 + 64     # short names: 96 px as before
