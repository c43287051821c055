"""LARM model and training configs: dataclasses, read from TOML (configs/*.toml).

A training config has a name, a seed and the tables ``[model]``, ``[data]``,
``[loss]``, ``[optim]`` and ``[log]``; every field is optional and checked like a
recipe's (unknown fields, wrong types and impossible values name the file and field).
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path

from artgen.errors import SpecError
from artgen.shards.loader import SHUFFLE_BUFFER
from artgen.tomlconfig import parse_table, read_toml

ATTENTION = ("full", "shared")
STATE_ENCODINGS = ("token", "pixel")
INITS = ("artgen", "official")
PART_BOX = ("balanced", "plain")
PERCEPTUAL_NETS = ("crn", "larm")     # artgen.larm.perceptual.NETWORKS


@dataclass
class ModelConfig:
    """The transformer and its tokenizers and head (the paper: 768 wide, 12 x 16 heads)."""
    patch: int = 8
    width: int = 768
    layers: int = 12
    heads: int = 16
    mlp_ratio: float = 4.0
    mlp_width: int = 0            # the MLP's hidden width; 0 = width * mlp_ratio
    # epsilon of the per-head query/key RMSNorm; 0 = torch's default (the dtype's
    # machine epsilon); LARM's released code uses 1e-5
    qk_eps: float = 0.0
    # how weights start: "artgen" (trunc-normal 0.02 on every linear layer; grown
    # tokenizer columns zero and new head rows copied from RGB's) or "official" (as
    # LARM's code: trunc-normal 0.02 on the blocks only, tokenizers and head at
    # PyTorch's default, grown columns and rows left at that init)
    init: str = "artgen"
    aux_heads: bool = True        # depth, foreground and part channels besides RGB
    joint_state: bool = True      # q appended to every patch token
    # "token": q once per patch vector, as LARM's released code; "pixel": q as one more
    # image channel, so p * p times per patch vector, on the footing of a ray channel
    # (under Adam each copy's weight moves as fast as one pixel's: see docs/larm.md)
    state_encoding: str = "token"
    # "token" only: q enters as q * state_scale and its tokenizer weights start divided
    # by it, so the model starts as at 1 and q's weights move state_scale times as fast
    # under Adam (64 at patch 8 follows "pixel"'s path: its p * p copies share gradients)
    state_scale: float = 1.0
    # "full": each target forms one sequence with the inputs, attention bidirectional
    # over all of it (the paper); "shared": inputs attend only to inputs, are encoded
    # once per sample, and every target attends to their cached keys and values.
    attention: str = "full"
    depth_range: tuple = (0.5, 3.0)   # predicted depth = lo + (hi - lo) * sigmoid(raw)
    checkpointing: bool = False   # recompute each block in backward (less memory)

    @property
    def hidden(self) -> int:
        """The MLP's hidden width."""
        return self.mlp_width or int(self.width * self.mlp_ratio)

    def record(self) -> dict:
        return dataclasses.asdict(self)


@dataclass
class DataConfig:
    build: str = ""               # a build folder (artgen build) or a shard list file
    split: str = "train"
    mode: str = "larm"            # larm: inputs at q=0 and at q=1; pretrain: any state
    inputs: int = 3               # per state in larm mode (the paper: 3 + 3), in all else
    targets: int = 2
    size: int = 256
    workers: int = 2              # DataLoader processes
    keys: list = field(default_factory=list)   # train on these samples only ([] = all)
    shuffle_buffer: int = SHUFFLE_BUFFER   # samples mixed across shards per reader (1: none)
    balance: str = "pad"          # equal samples per DDP rank: pad (repeat) | drop
    # the RGB given: "stored" (on its background, the anti-aliased fringe kept) or
    # "fg_on_white" (LARM's loader: the foreground pasted on white by the binary mask)
    rgb: str = "stored"
    # targets drawn from the views that are not inputs ("others") or from all of them,
    # an input view included ("all": LARM's loader)
    targets_from: str = "others"


@dataclass
class LossConfig:
    """Paper eq. 3: L = L_RGB + 2 L_D + L_MF + L_MP, L_RGB = MSE + 0.1 perceptual.
    LARM's released code: 10 MSE + 1 perceptual, plain fg BCE, plain part-box BCE."""
    mse: float = 1.0
    perceptual: float = 0.1
    depth: float = 2.0
    fg: float = 1.0
    part: float = 1.0
    vgg_weights: str = ""         # torchvision's vgg19 .pth or MatConvNet's .mat; "" = the
                                  # offline substitute
    # the perceptual network: "crn" (artgen's: max pooling, conv1_2..conv5_2) or "larm"
    # (LARM's loss_mask.py: average pooling, pool1..pool4 and relu5_4, pixel L1)
    perceptual_net: str = "crn"
    # the perceptual term counts from this step on (0 = from the start, as the paper);
    # on a CPU it is most of a small model's step, so short runs may add it late
    perceptual_from: int = 0
    # fg BCE: fg and bg pixels averaged apart, then together (true), or plain over all
    # pixels as LARM's code (false)
    fg_balanced: bool = True
    # the part term's box crop: "balanced" BCE, views without a part left out of the
    # mean; or "plain" BCE as LARM's code, views without a part adding 0 to the mean
    part_box: str = "balanced"


@dataclass
class OptimConfig:
    lr: float = 1e-4
    betas: tuple = (0.9, 0.95)
    weight_decay: float = 0.05    # not on norms and gains
    warmup_steps: int = 2500
    steps: int = 100_000
    min_lr_ratio: float = 0.0     # cosine decays to lr * min_lr_ratio
    grad_clip: float = 1.0
    batch_size: int = 8           # per process


@dataclass
class LogConfig:
    every: int = 10               # metrics.jsonl line every N steps
    samples_every: int = 500      # sample grid image every N steps (0 = never)
    checkpoint_every: int = 1000
    keep_checkpoints: int = 3
    eval_every: int = 0           # held-out target PSNR every N steps (0 = never) ...
    eval_split: str = "val"       # ... on the first `eval_samples` samples of this split
    eval_samples: int = 8


@dataclass
class TrainConfig:
    name: str = "larm"
    seed: int = 0
    model: ModelConfig = field(default_factory=ModelConfig)
    data: DataConfig = field(default_factory=DataConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    log: LogConfig = field(default_factory=LogConfig)
    path: str = ""

    def record(self) -> dict:
        out = dataclasses.asdict(self)
        out.pop("path")
        return out


#: model sizes a config may ask for (the paper's is 768 wide, 12 layers, 16 heads)
LIMITS = {"patch": 64, "width": 8192, "layers": 128, "heads": 128}


def check_model(m: ModelConfig, path: str = "<config>", prefix: str = "model.") -> None:
    def bad(name, problem):
        raise SpecError(path, prefix + name, problem)
    for name, top in LIMITS.items():
        if not 1 <= getattr(m, name) <= top:
            bad(name, f"{getattr(m, name)}: must lie in [1, {top}]")
    if not (math.isfinite(m.mlp_ratio) and 0 < m.mlp_ratio <= 16):
        bad("mlp_ratio", f"{m.mlp_ratio}: must lie in (0, 16]")
    if not 0 <= m.mlp_width <= 16 * LIMITS["width"]:
        bad("mlp_width", f"{m.mlp_width}: must lie in [0, {16 * LIMITS['width']}]")
    if not (math.isfinite(m.qk_eps) and 0 <= m.qk_eps <= 1):
        bad("qk_eps", f"{m.qk_eps}: must lie in [0, 1]")
    if m.init not in INITS:
        bad("init", f"'{m.init}': expected one of {', '.join(INITS)}")
    if m.width % m.heads:
        bad("heads", f"width {m.width} is not divisible by {m.heads} heads")
    if m.attention not in ATTENTION:
        bad("attention", f"'{m.attention}': expected one of {', '.join(ATTENTION)}")
    if m.state_encoding not in STATE_ENCODINGS:
        bad("state_encoding",
            f"'{m.state_encoding}': expected one of {', '.join(STATE_ENCODINGS)}")
    if not (math.isfinite(m.state_scale) and 0 < m.state_scale <= 1e4):
        bad("state_scale", f"{m.state_scale}: must lie in (0, 10000]")
    if m.state_scale != 1 and m.state_encoding != "token":
        bad("state_scale", f"{m.state_scale}: only the token encoding scales q")
    lo, hi = m.depth_range
    if not (math.isfinite(lo) and math.isfinite(hi) and 0 <= lo < hi):
        bad("depth_range", f"{[lo, hi]}: need 0 <= lo < hi, finite")


def _check(path: str, c: TrainConfig) -> None:
    def bad(name, problem):
        raise SpecError(path, name, problem)
    check_model(c.model, path)
    d = c.data
    if d.mode not in ("larm", "pretrain"):
        bad("data.mode", f"'{d.mode}': expected larm or pretrain")
    if not (1 <= d.inputs <= 64 and 1 <= d.targets <= 256):
        bad("data", "inputs must lie in [1, 64] and targets in [1, 256]")
    if not c.model.patch <= d.size <= 8192 or d.size % c.model.patch:
        bad("data.size", f"{d.size}: a multiple of the patch size {c.model.patch} in "
            f"[{c.model.patch}, 8192]")
    if not 0 <= d.workers <= 256:
        bad("data.workers", f"{d.workers}: must lie in [0, 256]")
    if not 1 <= d.shuffle_buffer <= 1_000_000:
        bad("data.shuffle_buffer", f"{d.shuffle_buffer}: must lie in [1, 1000000]")
    if d.balance not in ("pad", "drop"):
        bad("data.balance", f"'{d.balance}': expected pad or drop")
    if d.rgb not in ("stored", "fg_on_white"):
        bad("data.rgb", f"'{d.rgb}': expected stored or fg_on_white")
    if d.targets_from not in ("others", "all"):
        bad("data.targets_from", f"'{d.targets_from}': expected others or all")
    o = c.optim
    if not (math.isfinite(o.lr) and 0 < o.lr <= 10):
        bad("optim.lr", f"{o.lr}: must be a finite number in (0, 10]")
    if o.steps < 1 or o.warmup_steps < 0 or o.batch_size < 1:
        bad("optim", "need steps >= 1, warmup_steps >= 0, batch_size >= 1")
    if len(o.betas) != 2 or not all(math.isfinite(b) and 0 <= b < 1 for b in o.betas):
        bad("optim.betas", f"{list(o.betas)}: need two numbers in [0, 1)")
    if not (math.isfinite(o.weight_decay) and 0 <= o.weight_decay <= 10):
        bad("optim.weight_decay", f"{o.weight_decay}: must lie in [0, 10]")
    if not (math.isfinite(o.grad_clip) and o.grad_clip > 0):
        bad("optim.grad_clip", f"{o.grad_clip}: must be a finite number > 0")
    if not 0 <= o.min_lr_ratio <= 1:
        bad("optim.min_lr_ratio", "must lie in [0, 1]")
    if c.loss.perceptual_net not in PERCEPTUAL_NETS:
        bad("loss.perceptual_net", f"'{c.loss.perceptual_net}': expected one of "
            f"{', '.join(PERCEPTUAL_NETS)}")
    if c.loss.part_box not in PART_BOX:
        bad("loss.part_box", f"'{c.loss.part_box}': expected one of {', '.join(PART_BOX)}")
    for name, value in dataclasses.asdict(c.loss).items():
        if isinstance(value, bool):
            continue
        if isinstance(value, float) and not (math.isfinite(value) and value >= 0):
            bad(f"loss.{name}", f"{value}: must be a finite number >= 0")
        elif isinstance(value, int) and value < 0:
            bad(f"loss.{name}", "must be >= 0")
    if c.log.every < 1 or c.log.checkpoint_every < 1 or c.log.keep_checkpoints < 1:
        bad("log", "every, checkpoint_every and keep_checkpoints must be at least 1")
    if c.log.eval_every < 0 or c.log.eval_samples < 1:
        bad("log", "eval_every must be >= 0 and eval_samples >= 1")


def parse_config(table: dict, path: str = "<config>") -> TrainConfig:
    config = parse_table(TrainConfig, table, path)
    config.path = path
    _check(path, config)
    return config


def load_config(path: str | Path, build: str | None = None) -> TrainConfig:
    """Read and validate a training config; `build` overrides ``data.build``."""
    path = Path(path)
    table = read_toml(path, "config")
    config = parse_config(table, str(path))
    if build:
        config.data.build = str(build)
    if not config.data.build:
        raise SpecError(path, "data.build", "no build folder (set it here or pass --build)")
    return config
