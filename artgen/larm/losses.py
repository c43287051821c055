"""LARM's training loss (paper eq. 3), and the PSNR its reports log.

    L = w_mse MSE + w_perc Perceptual          on target views (RGB)
      + w_depth L_D + w_fg L_MF + w_part L_MP  on input and target views (aux heads)

L_D: L1 of depth over ground-truth foreground pixels, in units of the model's depth
range (|pred - gt| / (hi - lo)). L_MF: binary cross-entropy of the foreground logit,
foreground and background pixels averaged separately (then the two means averaged),
per view. L_MP: the same balanced BCE of the part logit, plus the same term again
inside the bounding box of the view's ground-truth part mask (small parts would
otherwise vanish in the average). A view without positives (or without negatives)
uses the class it has; a view with no part pixels adds no crop term.

LARM's released code (``model/loss_mask.py``) differs in two places, each a switch:
its L_MF is plain BCE over all pixels (``fg_balanced = false``), and its crop term is
plain BCE inside the box, a view without part pixels adding 0 to the mean over views
(``part_box = "plain"``). Where that code divides by zero (a part mask with no
background pixel, a batch with no foreground pixel for L_D) it gives NaN; here the
class that is there stands for both, and L_D of no foreground is 0.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F

from artgen.larm.config import LossConfig
from artgen.metrics import psnr_from_mse


def wide(x: torch.Tensor) -> torch.Tensor:
    """`x` in float32 or wider: bf16/fp16 predictions are scored in float32, float64
    stays float64 (the equivalence check against LARM's code runs in it)."""
    return x.to(torch.promote_types(x.dtype, torch.float32))


def balanced_bce(logits: torch.Tensor, target: torch.Tensor,
                 region: torch.Tensor | None = None) -> torch.Tensor:
    """Mean over views (B, V, 1, H, W) of the average of the positive-pixel and the
    negative-pixel mean BCE inside `region` (all pixels by default); views with an
    empty region are left out (0 when all are)."""
    bce = F.binary_cross_entropy_with_logits(wide(logits), target, reduction="none")
    region = torch.ones_like(target) if region is None else region.float()
    pos, neg = target * region, (1 - target) * region
    dims = (-3, -2, -1)
    n_pos, n_neg = pos.sum(dims), neg.sum(dims)
    mean_pos = (bce * pos).sum(dims) / n_pos.clamp(min=1)
    mean_neg = (bce * neg).sum(dims) / n_neg.clamp(min=1)
    has_pos, has_neg = (n_pos > 0).float(), (n_neg > 0).float()
    classes = has_pos + has_neg
    per_view = (mean_pos * has_pos + mean_neg * has_neg) / classes.clamp(min=1)
    valid = classes > 0
    return per_view[valid].mean() if valid.any() else bce.sum() * 0


def plain_bce(logits: torch.Tensor, target: torch.Tensor,
              region: torch.Tensor | None = None) -> torch.Tensor:
    """Mean over views (B, V, 1, H, W) of the mean BCE inside `region` (all pixels by
    default); a view with an empty region adds 0 and still counts, as in LARM's code."""
    bce = F.binary_cross_entropy_with_logits(wide(logits), target, reduction="none")
    region = torch.ones_like(target) if region is None else region.float()
    dims = (-3, -2, -1)
    return ((bce * region).sum(dims) / region.sum(dims).clamp(min=1)).mean()


def bbox_region(mask: torch.Tensor) -> torch.Tensor:
    """(…, 1, H, W) bool: the axis-aligned bounding box of each view's mask."""
    rows, cols = mask.any(-1), mask.any(-2)          # (..., 1, H), (..., 1, W)

    def span(a):                                     # between the first and last True
        return a.cummax(-1).values & a.flip(-1).cummax(-1).values.flip(-1)
    return span(rows)[..., :, None] & span(cols)[..., None, :]


def depth_l1(pred: torch.Tensor, gt: torch.Tensor, fg: torch.Tensor,
             depth_range: tuple) -> torch.Tensor:
    """L1 over foreground pixels, in units of the depth range."""
    n = fg.sum()
    err = (wide(pred) - gt).abs() * fg / (depth_range[1] - depth_range[0])
    return err.sum() / n.clamp(min=1)


def view_psnr(pred: torch.Tensor, gt: torch.Tensor) -> float:
    """Mean over views (B, V, 3, H, W) of the per-view PSNR in dB (images in [0, 1]),
    for the training reports: the per-view MSE here, the dB in `artgen.metrics`."""
    mse = ((pred.detach().float() - gt) ** 2).mean((-3, -2, -1))
    return float(psnr_from_mse(mse.cpu().numpy()).mean())


def larm_loss(pred: dict, truth: dict, weights: LossConfig, depth_range: tuple,
              perceptual=None) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """(total, terms) for model output `pred` and `truth` (see artgen.larm.batch)."""
    p, t = pred["target"], truth["target"]
    terms = {"mse": F.mse_loss(wide(p["rgb"]), t["rgb"])}
    if perceptual is not None and weights.perceptual > 0:
        terms["perceptual"] = perceptual(wide(p["rgb"].flatten(0, 1)),
                                         t["rgb"].flatten(0, 1))
    if "depth" in p:
        both = {k: torch.cat([pred["input"][k], p[k]], 1) for k in ("depth", "fg", "part")}
        gt = {k: torch.cat([truth["input"][k], t[k]], 1) for k in ("depth", "fg", "part")}
        terms["depth"] = depth_l1(both["depth"], gt["depth"], gt["fg"], depth_range)
        fg = balanced_bce if weights.fg_balanced else plain_bce
        box = balanced_bce if weights.part_box == "balanced" else plain_bce
        terms["fg"] = fg(both["fg"], gt["fg"])
        terms["part"] = balanced_bce(both["part"], gt["part"]) + box(
            both["part"], gt["part"], bbox_region(gt["part"] > 0))
    total = sum(getattr(weights, k) * v for k, v in terms.items())
    return total, terms
