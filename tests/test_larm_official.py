"""LARM's released checkpoints: the converter on state dicts written in the official
layout (key names, shapes and feature orders are facts of github sylviayuan-sy/LARM's
model/transformer_mask.py and model/larm_mask.py, written out here), the official
config, its loss switches and init. benchmarks/larm_official.py checks the whole model
and loss against that code itself (docs/results/larm_official.json)."""
import math
import pickle
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")
import torch.nn.functional as F  # noqa: E402

from artgen.cli.main import main  # noqa: E402
from artgen.larm import checkpoint, official  # noqa: E402
from artgen.larm.config import ModelConfig, parse_config  # noqa: E402
from artgen.larm.infer import Predictor, inputs_from_build  # noqa: E402
from artgen.larm.losses import larm_loss, plain_bce  # noqa: E402
from artgen.larm.model import LARM, patchify  # noqa: E402
from artgen.tomlconfig import read_toml  # noqa: E402
from shared_builds import shared_build  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
W, LAYERS, P, MLP = 32, 2, 4, 48
KEY = "refrigerator-0_joint_0_000"


def official_state(width=W, layers=LAYERS, p=P, mlp=MLP, q=True, prefix="module.",
                   xyz=True, seed=0) -> dict:
    """A state dict as LARM's code saves it (DDP-wrapped), every tensor random."""
    g = torch.Generator().manual_seed(seed)
    shapes = {"input_linear.weight": (width, 9 * p * p + q),
              "target_linear.weight": (width, 6 * p * p + q),
              "norm_1.weight": (width,), "norm_2.weight": (width,),
              "output_linear.weight": (6 * p * p, width)}
    for i in range(layers):
        shapes.update({f"model.{i}.norm_1.weight": (width,), f"model.{i}.norm_2.weight": (width,),
                       f"model.{i}.self_attention.qkv.weight": (3 * width, width),
                       f"model.{i}.self_attention.qnorm.weight": (width // 16,),
                       f"model.{i}.self_attention.knorm.weight": (width // 16,),
                       f"model.{i}.self_attention.out_linear.weight": (width, width),
                       f"model.{i}.in_linear.weight": (mlp, width),
                       f"model.{i}.out_linear.weight": (width, mlp)})
    if xyz:
        shapes.update({"output_xyz_linear.weight": (3 * p * p, width),
                       "xyz_net.conv_layers.0.weight": (32, 3, 3, 3),
                       "xyz_net.conv_layers.0.bias": (32,),
                       "xyz_net.conv_layers.1.running_mean": (32,)})
    state = {f"{prefix}decoder.{k}": torch.randn(s, generator=g) for k, s in shapes.items()}
    if xyz:
        state[f"{prefix}decoder.xyz_net.conv_layers.1.num_batches_tracked"] = torch.tensor(7)
    return state


def converted(tmp_path, state, name="model_198000.pth"):
    source = tmp_path / name
    torch.save(state, source)
    out = tmp_path / "converted.pt"
    official.convert(source, out, size=16, overwrite=True)
    return source, out


def test_tokenizer_columns_follow_the_official_patch_order_and_q_stays_last(tmp_path):
    state = official_state()
    w = state["module.decoder.input_linear.weight"]
    w.zero_()
    c, y, x = 4, 1, 2                          # channel 4 (a ray channel) at pixel (1, 2)
    w[5, (y * P + x) * 9 + c] = 1.0            # official features: (ph pw c)
    w[7, 9 * P * P] = 1.0                      # q, after the pixels
    _, out = converted(tmp_path, state)
    model, _ = checkpoint.load_model(out)
    image = torch.zeros(1, 1, 9, P, P)
    image[0, 0, c, y, x] = 1.0
    vec = patchify(image, P)[0, 0]             # artgen's (c, ph, pw) patch vector
    token = model.input_tokenizer.weight @ torch.cat([vec, torch.tensor([0.0])])
    assert torch.equal(token, F.one_hot(torch.tensor(5), W).float())
    q_only = model.input_tokenizer.weight @ torch.cat([torch.zeros_like(vec),
                                                       torch.tensor([1.0])])
    assert torch.equal(q_only, F.one_hot(torch.tensor(7), W).float())


def test_head_rows_follow_the_official_rgb_mask_depth_blocks(tmp_path):
    state = official_state()
    head = state["module.decoder.output_linear.weight"]
    _, out = converted(tmp_path, state)
    ours = checkpoint.load_model(out)[0].head.weight
    p2 = P * P
    for y in range(P):
        for x in range(P):
            pix = y * P + x
            for c in range(3):                 # official rgb block: (ph pw 3)
                assert torch.equal(ours[c * p2 + pix], head[pix * 3 + c])
            assert torch.equal(ours[3 * p2 + pix], head[5 * p2 + pix])        # depth
            assert torch.equal(ours[4 * p2 + pix], head[3 * p2 + 2 * pix + 1])  # fg
            assert torch.equal(ours[5 * p2 + pix], head[3 * p2 + 2 * pix])      # part


def test_conversion_round_trips_drops_the_xyz_branch_and_records_provenance(tmp_path):
    state = official_state()
    source, out = converted(tmp_path, state)
    model, loaded = checkpoint.load_model(out)
    config = model.config
    assert (config.width, config.layers, config.patch, config.hidden, config.heads,
            config.qk_eps, tuple(config.depth_range)) == (W, LAYERS, P, MLP, 16, 1e-5, (0, 5))
    back = official.to_official(model.state_dict(), config)
    kept = {k: v for k, v in state.items() if "xyz" not in k}
    assert set(back) == set(kept)
    assert all(torch.equal(back[k], v) for k, v in kept.items())
    record = loaded["provenance"]
    import hashlib
    assert record["sha256"] == hashlib.sha256(source.read_bytes()).hexdigest()
    assert record["dropped"] == sorted(k[len("module."):] for k in state if "xyz" in k)
    assert record["source_step"] == 198000 and record["tensors"] == len(state)
    assert loaded["config"]["loss"]["mse"] == 10.0 and loaded["config"]["data"]["size"] == 16
    # no 'module.' and no xyz branch: the same model
    _, again = converted(tmp_path, official_state(prefix="", xyz=False), "plain.pth")
    assert all(torch.equal(a, b) for a, b in zip(
        checkpoint.load_model(again)[0].state_dict().values(), model.state_dict().values()))
    # a pretraining-stage file (no q column) converts to a q-less model
    _, rgb_only = converted(tmp_path, official_state(q=False), "pre.pth")
    assert checkpoint.load_model(rgb_only)[0].config.joint_state is False


class Boom:
    def __reduce__(self):
        return (Path.touch, (Path(BOOM),))


BOOM = "/tmp/artgen-larm-convert-ran-code"


@pytest.mark.parametrize("case, message", [
    ("pickle", "can load safely"), ("list", "not a LARM state dict"),
    ("prefix", "not under '\\[module.\\]decoder.'"), ("block", "no tensor decoder.model.1.in_linear.weight"),
    ("rows", "not 6 p"), ("artgen", "already an artgen checkpoint"),
    ("extra", "is no tensor of LARM's model")])
def test_a_file_that_is_not_a_larm_state_dict_gets_one_line(tmp_path, capsys, case, message):
    Path(BOOM).unlink(missing_ok=True)
    source = tmp_path / "x.pth"
    state = official_state(xyz=False)
    if case == "pickle":
        source.write_bytes(pickle.dumps({"module.decoder.norm_1.weight": Boom()}))
    elif case == "list":
        torch.save(list(state.values()), source)
    elif case == "prefix":
        torch.save({k.replace("decoder.", "encoder."): v for k, v in state.items()}, source)
    elif case == "block":
        del state["module.decoder.model.1.in_linear.weight"]
        torch.save(state, source)
    elif case == "rows":
        state["module.decoder.output_linear.weight"] = torch.zeros(7, W)
        torch.save(state, source)
    elif case == "artgen":
        converted(tmp_path, state)
        source = tmp_path / "converted.pt"
    else:
        state["module.decoder.model.0.self_attention.bias"] = torch.zeros(3)
        torch.save(state, source)
    assert main(["larm", "convert", str(source), "--out", str(tmp_path / "o.pt")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(source) in err
    assert pytest.importorskip("re").search(message, err), err
    assert not (tmp_path / "o.pt").exists() and not Path(BOOM).exists()


@pytest.mark.parametrize("case, message", [
    ("nan", "tensor 'decoder.model.0.in_linear.weight' holds 1 NaN or infinite weights"),
    ("inf", "tensor 'decoder.norm_1.weight' holds 2 NaN or infinite weights"),
    ("sparse", "tensor 'decoder.norm_2.weight' is torch.sparse_coo"),
    ("expanded", "declare .* bytes but the file holds"),
    ("bool", "tensor 'decoder.norm_1.weight' is torch.bool, not a float tensor"),
    ("complex", "tensor 'decoder.norm_1.weight' is torch.complex64, not a float tensor"),
    ("hostile name", r"\\x1b\[31m.*\\u202e.*\\n"),
])
def test_weights_a_model_cannot_use_are_refused_naming_the_tensor(tmp_path, capsys, case,
                                                                   message):
    """Non-finite, sparse, boolean or complex weights, tensors that declare far more
    than the file holds (stride-0 views: 10 GB asked of a few kB), names that would
    drive the terminal: one line each, escaped, nothing written."""
    state = official_state(xyz=False)
    d = "module.decoder."
    if case == "nan":
        state[d + "model.0.in_linear.weight"][3, 4] = math.nan
    elif case == "inf":
        state[d + "norm_1.weight"][:2] = torch.tensor([math.inf, -math.inf])
    elif case == "sparse":
        state[d + "norm_2.weight"] = state[d + "norm_2.weight"].to_sparse()
    elif case == "expanded":       # a 1024-wide model, every weight one stored number
        state = {k: torch.zeros(1).expand(v.shape) for k, v in official_state(
            width=1024, layers=4, p=8, mlp=4096, xyz=False).items()}
    elif case in ("bool", "complex"):
        dtype = torch.bool if case == "bool" else torch.complex64
        state[d + "norm_1.weight"] = state[d + "norm_1.weight"].to(dtype)
    else:
        state[d + "model.0.\x1b[31mevil\u202e\n"] = torch.zeros(3)
    source = tmp_path / "x.pth"
    torch.save(state, source)
    assert source.stat().st_size < 200_000
    assert main(["larm", "convert", str(source), "--out", str(tmp_path / "o.pt")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and str(source) in err and err.isascii(), err
    assert pytest.importorskip("re").search(message, err), err
    assert not (tmp_path / "o.pt").exists()


def test_a_pickle_that_would_run_code_is_refused_without_torchs_advice(tmp_path, capsys):
    """torch's message says to load with weights_only=False: the one thing not to do
    with a stranger's file. The refusal names what the file would import, escaped."""
    Path(BOOM).unlink(missing_ok=True)
    source = tmp_path / "x.pth"
    torch.save({"module.decoder.norm_1.weight": Boom()}, source)
    Path(BOOM).unlink(missing_ok=True)
    assert main(["larm", "convert", str(source), "--out", str(tmp_path / "o.pt")]) == 2
    err = capsys.readouterr().err
    assert not Path(BOOM).exists()
    assert "weights_only=False" not in err and "pathlib" in err and err.count("\n") == 1


def test_the_official_config_file_is_the_code_and_the_released_model_size():
    path = REPO / "configs" / "larm_official.toml"
    config = parse_config(read_toml(path, "config"), str(path))
    expected = official.official_config().record()
    for table in ("model", "loss", "optim", "data"):
        assert config.record()[table] == expected[table], table
    model = LARM(config.model)
    assert sum(p.numel() for p in model.parameters()) == 104_863_872
    block = model.blocks[0]
    assert block.mlp[0].out_features == 4096 and block.heads == 16
    assert block.q_norm.eps == block.k_norm.eps == 1e-5
    # artgen's own default keeps torch's eps (existing checkpoints compute as before)
    assert LARM(ModelConfig(width=32, layers=1, heads=4)).blocks[0].q_norm.eps is None


def test_official_init_leaves_tokenizers_and_head_at_pytorchs_default_and_grows_fresh():
    torch.manual_seed(0)
    model = LARM(ModelConfig(width=64, layers=2, heads=4, init="official"))
    fan_in = model.input_tokenizer.weight.shape[1]
    bound = 1 / math.sqrt(fan_in)               # kaiming_uniform(a=sqrt(5))
    assert model.input_tokenizer.weight.abs().max() <= bound
    assert abs(model.input_tokenizer.weight.std() - bound / math.sqrt(3)) < 0.1 * bound
    assert abs(model.blocks[0].qkv.weight.std() - 0.02) < 0.002      # trunc-normal 0.02
    pre = LARM(ModelConfig(width=64, layers=2, heads=4, joint_state=False, init="official"))
    fresh = model.input_tokenizer.weight[:, -1].clone()
    checkpoint.grow(model, pre.state_dict())
    assert torch.equal(model.input_tokenizer.weight[:, -1], fresh)   # q's column: its init
    assert torch.equal(model.input_tokenizer.weight[:, :-1], pre.input_tokenizer.weight)


def test_the_official_loss_switches_score_as_larms_code_describes():
    g = torch.Generator().manual_seed(0)
    logits = torch.randn(1, 3, 1, 8, 8, generator=g)
    target = torch.zeros(1, 3, 1, 8, 8)
    target[0, 0, 0, 2:4, 3:6] = 1                 # a part in view 0 only
    bce = F.binary_cross_entropy_with_logits(logits, target, reduction="none")
    assert torch.allclose(plain_bce(logits, target), bce.mean())
    box = torch.zeros_like(target, dtype=torch.bool)
    box[0, 0, 0, 2:4, 3:6] = True
    # views without a part add 0 and count: the crop's mean over 3 views
    assert torch.allclose(plain_bce(logits, target, box), bce[box].mean() / 3)
    pred = {s: {"rgb": torch.rand(1, 3, 3, 8, 8, generator=g),
                "depth": torch.rand(1, 3, 1, 8, 8, generator=g) * 5,
                "fg": logits, "part": logits} for s in ("input", "target")}
    truth = {s: {"rgb": torch.rand(1, 3, 3, 8, 8, generator=g),
                 "depth": torch.rand(1, 3, 1, 8, 8, generator=g) * 5,
                 "fg": target, "part": target} for s in ("input", "target")}
    weights = official.official_config().loss
    weights.perceptual = 0
    _, terms = larm_loss(pred, truth, weights, (0.0, 5.0))
    assert torch.allclose(terms["fg"], bce.mean())
    # float64 stays float64 (no float32 cast in the scoring)
    _, wide = larm_loss({s: {k: v.double() for k, v in d.items()} for s, d in pred.items()},
                        {s: {k: v.double() for k, v in d.items()} for s, d in truth.items()},
                        weights, (0.0, 5.0))
    assert all(v.dtype == torch.float64 for v in wide.values())


@pytest.fixture(scope="module")
def build(tmp_path_factory):
    return shared_build(tmp_path_factory, "demo")


def test_a_converted_checkpoint_predicts_scores_and_fine_tunes(build, tmp_path):
    state = official_state(width=32, layers=1, p=8, mlp=64)
    source = tmp_path / "model_5.pth"
    torch.save(state, source)
    out = tmp_path / "released.pt"
    assert main(["larm", "convert", str(source), "--out", str(out), "--size", "64"]) == 0
    assert main(["larm", "convert", str(source), "--out", str(out)]) == 2     # exists
    predictor = Predictor(out, "cpu")
    given = inputs_from_build(build, KEY, size=64)
    item = predictor(given, [given.sample["cameras"][9]], [0.5])[0]
    assert item["rgb"].shape == (64, 64, 3) and 0 <= item["depth"].min() <= 5
    assert main(["larm", "test", str(out), "--build", str(build), "--split", "train",
                 "--samples", "1", "--grid", "2", "--grid-targets", "1",
                 "--out", str(tmp_path / "t")]) == 0
    config = tmp_path / "tune.toml"
    config.write_text(f"""
[model]
width = 32
layers = 1
heads = 16
patch = 8
mlp_width = 64
qk_eps = 1e-5
init = "official"
depth_range = [0.0, 5.0]
[data]
targets = 1
size = 64
workers = 0
keys = ["{KEY}"]
[loss]
mse = 10.0
perceptual = 0.0
fg_balanced = false
part_box = "plain"
[optim]
steps = 2
warmup_steps = 1
batch_size = 1
[log]
samples_every = 0
""")
    run = tmp_path / "run"
    assert main(["larm", "train", str(config), "--build", str(build), "--out", str(run),
                 "--init-from", str(out), "--no-progress"]) == 0
    tuned = checkpoint.load(run / "checkpoints" / "step_00000002.pt")
    first = tuned["model"]["input_tokenizer.weight"]
    start = checkpoint.load(out)["model"]["input_tokenizer.weight"]
    assert first.shape == start.shape and not torch.equal(first, start)
    assert np.isfinite(float(first.sum()))


def test_a_checkpoint_goes_back_to_larms_layout_with_its_xyz_branch(tmp_path, capsys):
    """`convert --to larm`: the converted (or fine-tuned) model back as LARM's state
    dict, every tensor of the source file in place (the xyz branch kept aside on the way
    in), or, from a model that never had one, the branch as LARM initialises it."""
    from artgen.cli.main import main
    state = official_state()
    state.update(official.xyz_branch(official.official_model(W, LAYERS, P, MLP)))
    state = {("module." + k if not k.startswith("module.") else k): v
             for k, v in state.items()}
    source, out = converted(tmp_path, state, "larm_v2_model_198000.pth")
    assert checkpoint.load(out)["provenance"]["source_step"] == 198000
    back = tmp_path / "back.pth"
    assert main(["larm", "convert", str(out), "--to", "larm", "--out", str(back)]) == 0
    assert "converted from" in capsys.readouterr().out
    written = torch.load(back, weights_only=True)
    assert set(written) == set(state) and all(torch.equal(written[k], v)
                                             for k, v in state.items())
    # a model of LARM's shape that never had the branch gets one, said, of LARM's shapes
    model, loaded = checkpoint.load_model(out)
    checkpoint.save(tmp_path / "bare.pt", {k: v for k, v in loaded.items()
                                            if k != "official_extra"})
    assert main(["larm", "convert", str(tmp_path / "bare.pt"), "--to", "larm", "--out",
                 str(tmp_path / "fresh.pth")]) == 0
    assert "made as LARM initialises it" in capsys.readouterr().out
    fresh = torch.load(tmp_path / "fresh.pth", weights_only=True)
    assert {k: v.shape for k, v in fresh.items()} == {k: v.shape for k, v in state.items()}
    # --like takes the branch from a file; a model of another shape is refused
    assert main(["larm", "convert", str(tmp_path / "bare.pt"), "--to", "larm", "--like",
                 str(source), "--out", str(tmp_path / "like.pth")]) == 0
    liked = torch.load(tmp_path / "like.pth", weights_only=True)
    assert all(torch.equal(liked[k], state[k]) for k in state if "xyz" in k)
    other = dict(loaded, config={**loaded["config"],
                                 "model": {**loaded["config"]["model"], "qk_eps": 0.0}})
    checkpoint.save(tmp_path / "other.pt", {k: v for k, v in other.items()
                                             if k not in ("official_extra", "sha256")})
    assert main(["larm", "convert", str(tmp_path / "other.pt"), "--to", "larm", "--out",
                 str(tmp_path / "no.pth")]) == 2
    assert "qk_eps" in capsys.readouterr().err


def test_the_step_comes_from_the_files_own_record_else_its_last_number(tmp_path):
    from pathlib import Path as P_
    assert official.source_step({"step": 12}, P_("model_5.pth")) == 12
    assert official.source_step({}, P_("larm_v2_model_198000.pth")) == 198000
    assert official.source_step({}, P_("model.pth")) is None
