"""LARM's released checkpoints as artgen checkpoints (and back): `artgen larm convert`
(`convert`) and `artgen larm convert --to larm` (`to_larm`).

LARM's code (github sylviayuan-sy/LARM, ``model/transformer_mask.py``) saves the state
dict of its DDP-wrapped model (``model_198000.pth``: ``module.decoder.*``, 125 tensors):

    input_linear, target_linear      tokenizers, (width, 9 p² [+ 1]) and (width, 6 p² [+ 1])
    norm_1, norm_2                   the LayerNorm after the tokenizers and before the head
    model.N.norm_1, model.N.norm_2   block N's LayerNorms
    model.N.self_attention.qkv, .qnorm, .knorm, .out_linear
    model.N.in_linear, model.N.out_linear     the MLP
    output_linear                    the head, (6 p², width)
    output_xyz_linear, xyz_net.*     a point-map branch that feeds only a loss term
                                     weighted 0: kept aside on conversion (the artgen
                                     checkpoint's ``official_extra``), and put back on
                                     the way to LARM, whose own loader is strict

Layouts differ in two places. A patch's features are ordered (ph, pw, c) there and
(c, ph, pw) here, so tokenizer columns are permuted (the joint state q stays last).
Head rows are [rgb (ph pw 3) | masks (ph pw 2: part, fg) | depth (ph pw 1)] there and
(c, ph, pw) over the channels rgb, depth, fg, part here. The official model's other
settings are facts of its code, not of the file: 16 heads, RMSNorm eps 1e-5, depth as
a sigmoid in units of depth / 5 (here ``depth_range = [0, 5]``).
"""
from __future__ import annotations

import hashlib
import io
import math
import re
from pathlib import Path

import numpy as np
import torch

from artgen.errors import DataError, UsageError
from artgen.files import write_bytes
from artgen.larm import checkpoint
from artgen.larm.config import (
    DataConfig,
    LogConfig,
    LossConfig,
    ModelConfig,
    OptimConfig,
    TrainConfig,
    check_model,
)
from artgen.larm.model import LARM

PREFIX = "decoder."
HEADS = 16                 # LARM's Block builds SelfAttention(hidden) with its default
QK_EPS = 1e-5
DEPTH_SCALE = 5.0          # official depth targets are clip(z, 0, 5) / 5
BLOCK = {"norm_1": "norm1", "norm_2": "norm2", "self_attention.qkv": "qkv",
         "self_attention.qnorm": "q_norm", "self_attention.knorm": "k_norm",
         "self_attention.out_linear": "proj", "in_linear": "mlp.0", "out_linear": "mlp.2"}
TOP = {"input_linear": "input_tokenizer", "target_linear": "target_tokenizer",
       "norm_1": "token_norm", "norm_2": "head_norm", "output_linear": "head"}
DROPPED = ("output_xyz_linear.", "xyz_net.")
#: the model settings that change the function LARM's code computes (not how it trains)
FUNCTION = ("heads", "qk_eps", "aux_heads", "state_encoding", "state_scale", "attention",
            "depth_range")


def official_model(width: int = 768, layers: int = 12, patch: int = 8,
                   mlp_width: int = 4096, joint_state: bool = True) -> ModelConfig:
    """The model config that computes LARM's released model (paper size by default)."""
    return ModelConfig(patch=patch, width=width, layers=layers, heads=HEADS,
                       mlp_width=mlp_width, qk_eps=QK_EPS, init="official",
                       aux_heads=True, joint_state=joint_state, state_encoding="token",
                       attention="full", depth_range=(0.0, DEPTH_SCALE), checkpointing=True)


def official_config(model: ModelConfig | None = None, size: int = 512) -> TrainConfig:
    """LARM's training setup (``configs/part.yaml``, ``trainer_mask.py``,
    ``model/loss_mask.py``) as an artgen config: 3 + 3 inputs and one target per
    sequence, 10 MSE + perceptual + plain fg BCE + part + plain box BCE + 2 depth."""
    return TrainConfig(
        name="larm-official", model=model or official_model(),
        data=DataConfig(mode="larm", inputs=3, targets=1, size=size, rgb="fg_on_white",
                        targets_from="all"),
        loss=LossConfig(mse=10.0, perceptual=1.0, perceptual_net="larm", depth=2.0, fg=1.0,
                        part=1.0, fg_balanced=False, part_box="plain"),
        optim=OptimConfig(lr=1e-4, betas=(0.9, 0.95), weight_decay=0.05,
                          warmup_steps=2500, steps=200_000, grad_clip=1.0, batch_size=2),
        log=LogConfig(every=20, samples_every=1000, checkpoint_every=2000))


def feature_order(channels: int, patch: int) -> np.ndarray:
    """perm with artgen feature j = official feature perm[j] for a patch of `channels`
    (artgen j = c p² + y p + x; official (y p + x) channels + c)."""
    return np.arange(channels * patch * patch).reshape(patch, patch, channels) \
        .transpose(2, 0, 1).reshape(-1)


def head_order(patch: int) -> np.ndarray:
    """perm with artgen head row j = official head row perm[j]."""
    p2 = patch * patch
    pixel = np.arange(p2)
    rgb = feature_order(3, patch)
    masks = 3 * p2 + 2 * pixel                # official mask channels: part, then fg
    return np.concatenate([rgb, 5 * p2 + pixel, masks + 1, masks])


def _tokenizer_order(columns: int, channels: int, patch: int) -> np.ndarray:
    order = feature_order(channels, patch)
    return np.concatenate([order, np.arange(order.size, columns)])   # q stays last


WEIGHT_DTYPES = (torch.float16, torch.bfloat16, torch.float32, torch.float64)


def _named(name: str) -> str:
    """A tensor's name as a message shows it: escaped (a name from a file may hold
    terminal escapes, a right-to-left override or a newline)."""
    return ascii(name)


def check_tensors(tensors: dict, path: str) -> None:
    """Refuse, naming the tensor, what a conversion must not take: a sparse or
    non-float tensor, tensors that declare more than the file holds (stride-0,
    ``expand``ed views: copying them would allocate what the file only claims), and
    weights that are NaN or infinite. Checked in that order, before anything is
    copied."""
    for name, t in tensors.items():
        if t.layout != torch.strided:
            raise DataError(f"{path}: tensor {_named(PREFIX + name)} is {t.layout} (weights "
                            "are dense tensors)")
        if t.dtype not in WEIGHT_DTYPES:
            raise DataError(f"{path}: tensor {_named(PREFIX + name)} is {t.dtype}, not a "
                            "float tensor of weights")
    storages = {t.untyped_storage().data_ptr(): t.untyped_storage().nbytes()
                for t in tensors.values()}
    held = sum(storages.values())
    declared = sum(t.numel() * t.element_size() for t in tensors.values())
    if declared > held:
        worst = max(tensors, key=lambda k: tensors[k].numel() * tensors[k].element_size()
                    - tensors[k].untyped_storage().nbytes())
        raise DataError(f"{path}: its tensors declare {declared:,} bytes but the file holds "
                        f"{held:,} for them (e.g. {_named(PREFIX + worst)}, a view that "
                        "repeats its storage); refused before anything is copied")
    for name, t in tensors.items():
        if not bool(torch.isfinite(t).all()):
            bad = int((~torch.isfinite(t)).sum())
            raise DataError(f"{path}: tensor {_named(PREFIX + name)} holds {bad:,} NaN or "
                            "infinite weights")


def _unwrap(state, path: str) -> dict:
    """The decoder's tensors of a loaded file, without ``module.`` and ``decoder.``."""
    if isinstance(state, dict) and state.get("format") == checkpoint.FORMAT:
        raise DataError(f"{path}: already an artgen checkpoint (nothing to convert)")
    for wrapper in ("state_dict", "model"):
        if isinstance(state, dict) and isinstance(state.get(wrapper), dict):
            state = state[wrapper]
    if not isinstance(state, dict) or not state:
        raise DataError(f"{path}: not a LARM state dict (a {type(state).__name__})")
    out = {}
    for key, value in state.items():
        if not isinstance(key, str) or not torch.is_tensor(value):
            raise DataError(f"{path}: not a LARM state dict ({ascii(key)} is not a named "
                            "tensor)")
        name = key[len("module."):] if key.startswith("module.") else key
        if not name.startswith(PREFIX):
            raise DataError(f"{path}: not a LARM state dict ({_named(key)} is not under "
                            "'[module.]decoder.')")
        out[name[len(PREFIX):]] = value
    return out


def _shape(tensors: dict, name: str, path: str) -> tuple:
    if name not in tensors:
        raise DataError(f"{path}: not a LARM state dict (no tensor decoder.{name})")
    return tuple(tensors[name].shape)


def infer_model(tensors: dict, path: str = "<state dict>") -> ModelConfig:
    """The model config a LARM state dict's shapes describe (see the module docstring)."""
    rows, width = (_shape(tensors, "output_linear.weight", path) + (0, 0))[:2]
    patch = math.isqrt(rows // 6) if rows % 6 == 0 else 0
    if patch < 1 or 6 * patch * patch != rows:
        raise DataError(f"{path}: decoder.output_linear.weight has {rows} rows, not 6 p² "
                        "for a patch size p")
    columns = _shape(tensors, "input_linear.weight", path)
    joint = columns == (width, 9 * patch * patch + 1)
    if not joint and columns != (width, 9 * patch * patch):
        raise DataError(f"{path}: decoder.input_linear.weight is {columns}, not "
                        f"({width}, {9 * patch * patch}[+1]) for patch {patch}")
    layers = {int(m.group(1)) for k in tensors if (m := re.match(r"model\.(\d+)\.", k))}
    if not layers or layers != set(range(len(layers))):
        raise DataError(f"{path}: blocks decoder.model.N are missing or not numbered "
                        f"0..N-1 ({sorted(layers)[:8]})")
    mlp = _shape(tensors, "model.0.in_linear.weight", path)[0]
    if width % HEADS:
        raise DataError(f"{path}: width {width} is not divisible by LARM's {HEADS} heads")
    config = official_model(width, len(layers), patch, mlp, joint)
    try:
        check_model(config, path)
    except Exception as exc:  # noqa: BLE001 - SpecError names the field
        raise DataError(f"{path}: its shapes describe no model artgen can build ({exc})") \
            from None
    return config


def to_artgen(tensors: dict, config: ModelConfig, path: str = "<state dict>"
              ) -> tuple[dict, list[str]]:
    """(artgen state dict, dropped official names) of the official decoder tensors."""
    with torch.device("meta"):                       # shapes only, nothing allocated
        reference = LARM(config).state_dict()
    wanted = {k[len("module." + PREFIX):]: v.shape
              for k, v in to_official(reference, config).items()}
    dropped = sorted(PREFIX + k for k in tensors if k.startswith(DROPPED))
    kept = {k: v for k, v in tensors.items() if not k.startswith(DROPPED)}
    problems = [f"{_named(PREFIX + k)} is no tensor of LARM's model"
                for k in sorted(set(kept) - set(wanted))]
    problems += [f"no tensor decoder.{k}" for k in sorted(set(wanted) - set(kept))]
    problems += [f"decoder.{k} has shape {tuple(kept[k].shape)}, not {tuple(shape)}"
                 for k, shape in wanted.items() if k in kept and kept[k].shape != shape]
    if problems:
        more = f" (and {len(problems) - 3} more)" if len(problems) > 3 else ""
        raise DataError(f"{path}: not the LARM model its shapes describe: "
                        + "; ".join(problems[:3]) + more)
    check_tensors(kept, path)
    out = {}
    for name, value in kept.items():
        stem, _, leaf = name.rpartition(".")
        block = re.fullmatch(r"model\.(\d+)\.(.+)", stem)
        out[f"blocks.{block.group(1)}.{BLOCK[block.group(2)]}.{leaf}" if block
            else f"{TOP[stem]}.{leaf}"] = value
    p = config.patch
    for name, channels in (("input_tokenizer.weight", 9), ("target_tokenizer.weight", 6)):
        perm = _tokenizer_order(out[name].shape[1], channels, p)
        out[name] = out[name][:, torch.from_numpy(perm)]
    out["head.weight"] = out["head.weight"][torch.from_numpy(head_order(p))]
    return {k: out[k].contiguous() for k in reference}, dropped


def to_official(model_state: dict, config: ModelConfig) -> dict:
    """The official layout (``module.decoder.*``, no xyz branch) of an artgen state dict
    of an official-shaped model: the inverse of :func:`to_artgen`."""
    back = {v: k for k, v in TOP.items()}
    inverse = {v: k for k, v in BLOCK.items()}
    p, out = config.patch, {}
    for name, value in model_state.items():
        stem, _, leaf = name.rpartition(".")
        block = re.fullmatch(r"blocks\.(\d+)\.(.+)", stem)
        if block:
            key = f"model.{block.group(1)}.{inverse[block.group(2)]}.{leaf}"
        else:
            key = f"{back[stem]}.{leaf}"
        if stem.endswith("tokenizer"):
            perm = _tokenizer_order(value.shape[1], 9 if stem.startswith("input") else 6, p)
            value = value[:, torch.from_numpy(np.argsort(perm))]
        elif stem == "head":
            value = value[torch.from_numpy(np.argsort(head_order(p)))]
        out["module." + PREFIX + key] = value.contiguous()
    return out


def file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def convert(source: str | Path, out: str | Path, size: int = 512,
            overwrite: bool = False) -> dict:
    """Write the artgen checkpoint of LARM state dict `source` to `out` (atomically);
    returns its provenance record. Nothing in `source` is run (``weights_only``)."""
    source, out = Path(source), Path(out)
    if out.exists() and not overwrite:
        raise UsageError(f"{out}: exists (pass --overwrite to replace it)")
    loaded = checkpoint.read_torch_file(source, "LARM checkpoint")
    tensors = _unwrap(loaded, str(source))
    config = infer_model(tensors, str(source))
    if size % config.patch:
        raise UsageError(f"--size {size}: not a multiple of the patch size {config.patch}")
    state, dropped = to_artgen(tensors, config, str(source))
    provenance = {"source": str(source.resolve()), "sha256": file_sha256(source),
                  "layout": "LARM official state dict (model/transformer_mask.py)",
                  "tensors": len(tensors), "dropped": dropped,
                  "source_step": source_step(loaded, source)}
    checkpoint.save(out, {"model": state, "config": official_config(config, size).record(),
                          "step": 0, "provenance": provenance,
                          "official_extra": {k: tensors[k[len(PREFIX):]] for k in dropped}})
    return provenance


def source_step(loaded, path: Path) -> int | None:
    """The training step of an official file: its own record (a wrapped file's
    ``step``, ``iteration`` or ``global_step``), else the last number of its name
    (``larm_v2_model_198000.pth``: 198000)."""
    if isinstance(loaded, dict):
        for key in ("step", "iteration", "global_step"):
            value = loaded.get(key)
            if isinstance(value, int) and not isinstance(value, bool) and value >= 0:
                return value
    numbers = re.findall(r"\d+", path.stem)
    return int(numbers[-1]) if numbers else None


def xyz_branch(config: ModelConfig, seed: int = 0) -> dict:
    """The official point-map branch (``output_xyz_linear``, ``xyz_net``) as LARM's
    code initialises it (PyTorch's default layer init; batch norms at 1, 0 and fresh
    statistics), drawn from `seed`: what a model trained without it is handed back
    with, so that LARM's strict loader takes the file (its output feeds only a loss
    term weighted 0)."""
    from torch import nn
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        head = nn.Linear(config.width, 3 * config.patch ** 2, bias=False)
        net = nn.Sequential(nn.Conv2d(3, 32, 3, padding=1), nn.BatchNorm2d(32), nn.ReLU(),
                            nn.Conv2d(32, 64, 3, padding=1), nn.BatchNorm2d(64), nn.ReLU(),
                            nn.ConvTranspose2d(64, 32, 3, padding=1), nn.BatchNorm2d(32),
                            nn.ReLU(), nn.ConvTranspose2d(32, 3, 3, padding=1))
    out = {f"{PREFIX}output_xyz_linear.weight": head.weight.detach()}
    out.update({f"{PREFIX}xyz_net.conv_layers.{k}": v.detach()
                for k, v in net.state_dict().items()})
    return out


def to_larm(source: str | Path, out: str | Path, like: str | Path | None = None,
            overwrite: bool = False) -> dict:
    """Write artgen checkpoint `source` as the state dict LARM's own code loads strict
    (``inference/inference.py``: ``module.decoder.*``, the xyz branch included) to
    `out`; the xyz branch from the official file `like`, else from the one `source`
    was converted from (its ``official_extra``), else made as LARM initialises it.
    Returns a record of what was written and where the branch came from."""
    source, out = Path(source), Path(out)
    if out.exists() and not overwrite:
        raise UsageError(f"{out}: exists (pass --overwrite to replace it)")
    model, state = checkpoint.load_model(source)
    config = model.config
    shaped = official_model(config.width, config.layers, config.patch, config.hidden,
                            config.joint_state)
    def value(c: ModelConfig, k: str):
        v = getattr(c, k)
        return tuple(map(float, v)) if k == "depth_range" else v
    differ = [k for k in FUNCTION if value(config, k) != value(shaped, k)]
    if config.hidden != shaped.hidden:
        differ.insert(0, "mlp_width")
    if differ:
        raise UsageError(f"{source}: not a model of LARM's shape ({', '.join(differ[:3])} "
                         "differ from configs/larm_official.toml's): LARM's code cannot "
                         "load it")
    tensors = to_official(model.state_dict(), config)
    if like is not None:
        like = Path(like)
        found = _unwrap(checkpoint.read_torch_file(like, "LARM checkpoint"), str(like))
        extra = {PREFIX + k: v for k, v in found.items() if k.startswith(DROPPED)}
        origin = f"the xyz branch of {like}"
    elif state.get("official_extra"):
        extra, origin = dict(state["official_extra"]), "the xyz branch of the file it was " \
            "converted from"
    else:
        extra, origin = xyz_branch(config), "the xyz branch made as LARM initialises it " \
            "(seed 0): this model never had one"
    expected = {k: v.shape for k, v in xyz_branch(config).items()}
    wrong = sorted(k for k in expected if k not in extra or extra[k].shape != expected[k])
    if wrong:
        raise DataError(f"{like or source}: its xyz branch does not fit this model "
                        f"({wrong[0]})")
    tensors.update({"module." + k: v.contiguous() for k, v in extra.items()})
    buffer = io.BytesIO()
    torch.save(tensors, buffer)
    write_bytes(out, buffer.getvalue())
    return {"tensors": len(tensors), "xyz": origin, "step": state.get("step", 0)}
