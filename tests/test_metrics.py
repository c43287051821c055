"""artgen.metrics: the one PSNR, SSIM and IoU every part reports."""
import numpy as np
import pytest

from artgen.metrics import iou, psnr, psnr_from_mse, ssim


def test_psnr_of_a_known_error_in_uint8_and_float():
    truth = np.zeros((4, 4, 3), np.uint8)
    pred = np.full((4, 4, 3), 51, np.uint8)                  # 0.2 everywhere
    assert psnr(pred, truth) == pytest.approx(-10 * np.log10(0.04))
    assert psnr(pred / 255.0, truth / 255.0) == pytest.approx(psnr(pred, truth))
    assert psnr(truth, truth) == pytest.approx(100.0)          # capped, not infinite
    assert psnr_from_mse(np.array([0.01, 1e-4])).tolist() == pytest.approx([20, 40])


def test_iou_of_masks_and_of_two_empty_masks():
    a = np.zeros((4, 4), bool)
    b = a.copy()
    a[:2] = True                   # 8 pixels
    b[1:3] = True                  # 8 pixels, 4 shared
    assert iou(a, b) == pytest.approx(4 / 12)
    assert iou(np.zeros((2, 2), bool), np.zeros((2, 2), bool)) == 1.0


def test_ssim_of_constant_images_is_the_luminance_term():
    a, b = 0.3, 0.6                 # no variance: SSIM = (2ab + C1) / (a^2 + b^2 + C1)
    c1 = 0.01 ** 2
    value = ssim(np.full((16, 16), a), np.full((16, 16), b))
    assert value == pytest.approx((2 * a * b + c1) / (a * a + b * b + c1))
    noise = np.random.default_rng(0).random((20, 24, 3))
    assert ssim(noise, noise) == pytest.approx(1.0)


def test_ssim_matches_a_direct_2d_convolution():
    """The separable numpy filter against torch's conv2d with the 2D Gaussian window."""
    torch = pytest.importorskip("torch")
    import torch.nn.functional as F
    rng = np.random.default_rng(1)
    p = rng.integers(0, 256, (23, 31, 3), dtype=np.uint8)
    t = np.clip(p + rng.normal(0, 30, p.shape), 0, 255).astype(np.uint8)
    x = torch.arange(11, dtype=torch.float64) - 5
    g = torch.exp(-x ** 2 / (2 * 1.5 ** 2))
    k = (g[:, None] * g[None, :] / g.sum() ** 2).expand(3, 1, 11, 11)
    P, T = (torch.from_numpy(a / 255.0).permute(2, 0, 1)[None] for a in (p, t))

    def blur(z):
        return F.conv2d(z, k, groups=3)

    mp, mt = blur(P), blur(T)
    vp, vt, cov = blur(P * P) - mp ** 2, blur(T * T) - mt ** 2, blur(P * T) - mp * mt
    c1, c2 = 0.01 ** 2, 0.03 ** 2
    ref = ((2 * mp * mt + c1) * (2 * cov + c2)) / ((mp ** 2 + mt ** 2 + c1) * (vp + vt + c2))
    assert ssim(p, t) == pytest.approx(float(ref.mean()), abs=1e-9)
    mask = np.zeros(p.shape[:2], bool)
    mask[8:12, 14:20] = True                  # windows centred there: ref[0, :, 3:7, 9:15]
    assert ssim(p, t, mask=mask) == pytest.approx(float(ref[0, :, 3:7, 9:15].mean()),
                                                  abs=1e-9)
    assert np.isnan(ssim(p, t, mask=np.zeros_like(mask)))
    with pytest.raises(ValueError, match="smaller than the window"):
        ssim(p[:5], t[:5])
