"""The LARM model: a decoder-only transformer over posed input views and target rays.

Tokens: each input view's pixels [rgb * 2 - 1, Plücker ray (d, o x d)] are cut into
p x p patches, the view's joint state q is appended to every patch vector (once, as in
LARM's code, or with ``state_encoding = "pixel"`` as one more image channel), and a
bias-free linear layer maps it to the model width, followed by a LayerNorm (as in
LARM's and LVSM's code), so the residual stream starts at unit scale whatever the
tokenizer's weights grow to. Target views have only rays (and their q), through a
tokenizer of their own. No positional embedding: the rays are the position.

Transformer: pre-LayerNorm blocks, per-head RMSNorm of queries and keys, PyTorch's
scaled_dot_product_attention (flash attention on GPU), a GELU MLP; no biases anywhere.
The same function as LARM's released code (``model/transformer_mask.py``) when the
config says so (``configs/larm_official.toml``); :mod:`artgen.larm.official` converts
its checkpoints.

Several targets per sample (``config.attention``):
  * ``full`` (the paper): each target is one sequence with all input tokens, attention
    bidirectional over all of it; the inputs are tokenized once and broadcast, so
    they are re-encoded by the transformer once per target (they attend to it).
  * ``shared``: input tokens attend only to input tokens, so the transformer runs over
    them once per sample; each target's tokens attend to the inputs' cached keys and
    values of the same layer and to themselves. Targets never see each other in
    either mode, so a prediction does not depend on which other targets are asked for.

One head on every token (input and target views), unpatchified: RGB (sigmoid) and,
with ``aux_heads``, depth (mapped into ``depth_range``), a foreground logit and a
part logit.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn
from torch.utils.checkpoint import checkpoint

from artgen.larm.config import ModelConfig

RGB, AUX = ("rgb",), ("depth", "fg", "part")


def patchify(x: torch.Tensor, p: int) -> torch.Tensor:
    """(B, V, C, H, W) -> (B, V * H/p * W/p, C * p * p), features ordered (C, p, p)."""
    b, v, c, h, w = x.shape
    x = x.reshape(b, v, c, h // p, p, w // p, p).permute(0, 1, 3, 5, 2, 4, 6)
    return x.reshape(b, v * (h // p) * (w // p), c * p * p)


def unpatchify(t: torch.Tensor, views: int, c: int, h: int, w: int, p: int) -> torch.Tensor:
    """The inverse of :func:`patchify`."""
    b = t.shape[0]
    t = t.reshape(b, views, h // p, w // p, c, p, p).permute(0, 1, 4, 2, 5, 3, 6)
    return t.reshape(b, views, c, h, w)


class Block(nn.Module):
    """Pre-LN transformer block with QK RMSNorm; optional prefix keys/values."""

    def __init__(self, width: int, heads: int, hidden: int, qk_eps: float | None = None):
        super().__init__()
        self.heads = heads
        self.norm1 = nn.LayerNorm(width, bias=False)
        self.qkv = nn.Linear(width, 3 * width, bias=False)
        self.q_norm = nn.RMSNorm(width // heads, eps=qk_eps)
        self.k_norm = nn.RMSNorm(width // heads, eps=qk_eps)
        self.proj = nn.Linear(width, width, bias=False)
        self.norm2 = nn.LayerNorm(width, bias=False)
        self.mlp = nn.Sequential(nn.Linear(width, hidden, bias=False), nn.GELU(),
                                 nn.Linear(hidden, width, bias=False))

    def forward(self, x: torch.Tensor, prefix: tuple | None = None):
        """x (B, N, d); prefix (k, v) of shape (B, heads, M, d/heads) that x also
        attends to. Returns (x', (k, v)) with this block's keys and values of x."""
        b, n, d = x.shape
        q, k, v = self.qkv(self.norm1(x)).view(b, n, 3, self.heads, d // self.heads) \
            .permute(2, 0, 3, 1, 4)
        q, k = self.q_norm(q), self.k_norm(k)
        keys, values = (k, v) if prefix is None else (torch.cat([prefix[0], k], 2),
                                                       torch.cat([prefix[1], v], 2))
        a = F.scaled_dot_product_attention(q, keys, values)
        x = x + self.proj(a.transpose(1, 2).reshape(b, n, d))
        x = x + self.mlp(self.norm2(x))
        return x, (k, v)


@dataclass
class Views:
    """What the model sees of a set of views (all tensors batch-first)."""
    rays: torch.Tensor              # (B, V, 6, H, W) Plücker
    q: torch.Tensor                 # (B, V)
    rgb: torch.Tensor | None = None  # (B, V, 3, H, W) in [0, 1]; inputs only


class LARM(nn.Module):
    def __init__(self, config: ModelConfig):
        super().__init__()
        self.config = c = config
        p2 = c.patch * c.patch
        extra = 0 if not c.joint_state else p2 if c.state_encoding == "pixel" else 1
        self.input_tokenizer = nn.Linear(9 * p2 + extra, c.width, bias=False)
        self.target_tokenizer = nn.Linear(6 * p2 + extra, c.width, bias=False)
        self.token_norm = nn.LayerNorm(c.width, bias=False)
        self.blocks = nn.ModuleList(Block(c.width, c.heads, c.hidden, c.qk_eps or None)
                                    for _ in range(c.layers))
        self.head_norm = nn.LayerNorm(c.width, bias=False)
        self.head = nn.Linear(c.width, self.channels * p2, bias=False)
        # "official": tokenizers and head keep PyTorch's default init, as in LARM's code
        (self.blocks if c.init == "official" else self).apply(self._init)
        if c.joint_state and c.state_encoding == "token":
            with torch.no_grad():         # q's weight column, so q * scale starts as q
                for tokenizer in (self.input_tokenizer, self.target_tokenizer):
                    tokenizer.weight[:, -1] /= c.state_scale

    @property
    def outputs(self) -> tuple[str, ...]:
        return RGB + (AUX if self.config.aux_heads else ())

    @property
    def channels(self) -> int:
        return 3 + (3 if self.config.aux_heads else 0)

    @staticmethod
    def _init(module: nn.Module) -> None:
        if isinstance(module, nn.Linear):
            nn.init.trunc_normal_(module.weight, std=0.02)

    def _tokens(self, tokenizer: nn.Linear, pixels: torch.Tensor, q: torch.Tensor):
        encoding = self.config.state_encoding if self.config.joint_state else None
        if encoding == "pixel":
            b, v, _, h, w = pixels.shape
            q_image = q[:, :, None, None, None].to(pixels.dtype).expand(b, v, 1, h, w)
            pixels = torch.cat([pixels, q_image], 2)
        t = patchify(pixels, self.config.patch)
        if encoding == "token":
            per_view = t.shape[1] // q.shape[1]
            q = q * self.config.state_scale
            t = torch.cat([t, q.repeat_interleave(per_view, 1)[..., None].to(t.dtype)], -1)
        return self.token_norm(tokenizer(t))

    def _run(self, block: Block, x: torch.Tensor, prefix=None):
        if self.config.checkpointing and self.training:
            return checkpoint(block, x, prefix, use_reentrant=False)
        return block(x, prefix)

    def _decode(self, x: torch.Tensor, views: int, h: int, w: int) -> dict:
        p = self.config.patch
        raw = unpatchify(self.head(self.head_norm(x)), views, self.channels, h, w, p)
        out = {"rgb": torch.sigmoid(raw[:, :, :3])}
        if self.config.aux_heads:
            lo, hi = self.config.depth_range
            out["depth"] = lo + (hi - lo) * torch.sigmoid(raw[:, :, 3:4])
            out["fg"], out["part"] = raw[:, :, 4:5], raw[:, :, 5:6]
        return out

    def forward(self, inputs: Views, targets: Views) -> dict:
        """Predictions {"input": {...}, "target": {...}}, each with rgb (B, V, 3, H, W)
        in [0, 1] and, with aux heads, depth (B, V, 1, H, W) and fg/part logits."""
        b, vi, _, h, w = inputs.rays.shape
        vt = targets.rays.shape[1]
        x_in = self._tokens(self.input_tokenizer,
                            torch.cat([inputs.rgb * 2 - 1, inputs.rays], 2), inputs.q)
        # every target is its own sequence: (B * T, tokens per view, d)
        x_t = self._tokens(self.target_tokenizer, targets.rays.reshape(b * vt, 1, 6, h, w),
                           targets.q.reshape(b * vt, 1))
        n_in = x_in.shape[1]
        if self.config.attention == "full":
            x = torch.cat([x_in.repeat_interleave(vt, 0), x_t], 1)
            for block in self.blocks:
                x, _ = self._run(block, x)
            x_in = x[:, :n_in].reshape(b, vt, n_in, -1).mean(1)   # inputs, averaged over
            x_t = x[:, n_in:]                                      # their per-target copies
        else:
            for block in self.blocks:
                x_in, (k, v) = self._run(block, x_in)
                x_t, _ = self._run(block, x_t, (k.repeat_interleave(vt, 0),
                                                v.repeat_interleave(vt, 0)))
        target = self._decode(x_t.reshape(b, vt * x_t.shape[1], -1), vt, h, w)
        return {"input": self._decode(x_in, vi, h, w), "target": target}

    def tokens(self, inputs: int, targets: int, h: int, w: int) -> int:
        """Tokens the transformer processes for one sample (for throughput figures)."""
        per_view = (h // self.config.patch) * (w // self.config.patch)
        if self.config.attention == "full":
            return targets * (inputs + 1) * per_view
        return (inputs + targets) * per_view
