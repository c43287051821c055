"""Image metrics, once for everyone: PSNR, SSIM and mask IoU on plain numpy arrays.

LARM's training reports, the held-out evaluation, reconstruction's scores and QA all
call these, so a number called PSNR means the same everywhere. Images are uint8
(0..255) or float in [0, 1]; masks are boolean.
"""
from __future__ import annotations

import numpy as np

MIN_MSE = 1e-10          # PSNR is capped at 100 dB (identical images)


def _unit(image: np.ndarray) -> np.ndarray:
    image = np.asarray(image)
    return image.astype(np.float64) / (255.0 if image.dtype == np.uint8 else 1.0)


def psnr_from_mse(mse):
    """PSNR in dB of a mean squared error on [0, 1] images (elementwise on arrays)."""
    return -10 * np.log10(np.maximum(mse, MIN_MSE))


def psnr(pred: np.ndarray, truth: np.ndarray) -> float:
    """PSNR in dB of two images (or of the same pixels of two images)."""
    return float(psnr_from_mse(np.mean((_unit(pred) - _unit(truth)) ** 2)))


def iou(a: np.ndarray, b: np.ndarray) -> float:
    """Intersection over union of two boolean masks (1 when both are empty)."""
    a, b = np.asarray(a, bool), np.asarray(b, bool)
    union = (a | b).sum()
    return float((a & b).sum() / union) if union else 1.0


def _blur(x: np.ndarray, g: np.ndarray) -> np.ndarray:
    """Separable valid-area filtering of (H, W, C) by the 1D kernel `g`."""
    windows = np.lib.stride_tricks.sliding_window_view
    x = windows(x, len(g), axis=0) @ g                    # (H', W, C)
    return windows(x, len(g), axis=1) @ g                 # (H', W', C)


def ssim(pred: np.ndarray, truth: np.ndarray, window: int = 11, sigma: float = 1.5,
         mask: np.ndarray | None = None) -> float:
    """Mean SSIM of two (H, W) or (H, W, C) images (Wang et al. 2004: a Gaussian
    window of 11 pixels, sigma 1.5, C1 = 0.01^2, C2 = 0.03^2, over the window's valid
    area; the mean over channels and positions). With `mask` (H, W) bool, the mean over
    the windows centred on its pixels only (NaN when none is)."""
    p, t = _unit(pred), _unit(truth)
    if p.shape != t.shape:
        raise ValueError(f"ssim: images of shapes {p.shape} and {t.shape}")
    if p.ndim == 2:
        p, t = p[..., None], t[..., None]
    if min(p.shape[:2]) < window:
        raise ValueError(f"ssim: images of {p.shape[:2]} are smaller than the window {window}")
    x = np.arange(window) - (window - 1) / 2
    g = np.exp(-x ** 2 / (2 * sigma ** 2))
    g /= g.sum()
    mu_p, mu_t = _blur(p, g), _blur(t, g)
    var_p = _blur(p * p, g) - mu_p ** 2
    var_t = _blur(t * t, g) - mu_t ** 2
    cov = _blur(p * t, g) - mu_p * mu_t
    c1, c2 = 0.01 ** 2, 0.03 ** 2
    value = ((2 * mu_p * mu_t + c1) * (2 * cov + c2)) / (
        (mu_p ** 2 + mu_t ** 2 + c1) * (var_p + var_t + c2))
    if mask is None:
        return float(value.mean())
    r = window // 2
    inside = np.asarray(mask, bool)[r:r + value.shape[0], r:r + value.shape[1]]
    return float(value[inside].mean()) if inside.any() else float("nan")
