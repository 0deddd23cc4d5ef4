"""Stage-1 loss terms (paper §2.1): L = Lp + λc Lc + λn Ln + λd Ld, as pure functions of renders.

All images are [H,W,C]; normals are in one common frame (world) and unnormalised where rendered.
"""

from __future__ import annotations

from typing import Optional

import torch
import torch.nn.functional as F
from torch import Tensor


def _gaussian_window(size: int, sigma: float, dtype: torch.dtype, device: torch.device) -> Tensor:
    x = torch.arange(size, dtype=dtype, device=device) - (size - 1) / 2
    g = torch.exp(-(x ** 2) / (2 * sigma ** 2))
    g = g / g.sum()
    return g[:, None] * g[None, :]


def ssim(pred: Tensor, gt: Tensor, window: int = 11, sigma: float = 1.5) -> Tensor:
    """Mean SSIM of two [H,W,C] images in [0,1]: 11×11 Gaussian window (σ 1.5), zero padding ('same'),
    C1 = 0.01², C2 = 0.03², as 3DGS/2DGS `utils/loss_utils.py`."""
    c = pred.shape[-1]
    x, y = pred.permute(2, 0, 1)[None], gt.permute(2, 0, 1)[None]
    w = _gaussian_window(window, sigma, pred.dtype, pred.device).expand(c, 1, window, window)
    conv = lambda t: F.conv2d(t, w, padding=window // 2, groups=c)  # noqa: E731
    mu_x, mu_y = conv(x), conv(y)
    sxx = conv(x * x) - mu_x ** 2
    syy = conv(y * y) - mu_y ** 2
    sxy = conv(x * y) - mu_x * mu_y
    c1, c2 = 0.01 ** 2, 0.03 ** 2
    s = ((2 * mu_x * mu_y + c1) * (2 * sxy + c2)) / ((mu_x ** 2 + mu_y ** 2 + c1) * (sxx + syy + c2))
    return s.mean()


def photometric_loss(pred: Tensor, gt: Tensor, lambda_dssim: float, mask: Optional[Tensor] = None) -> Tensor:
    """Lp = (1 - λ) L1 + λ (1 - SSIM); with a [H,W,1] mask both images are multiplied by it first."""
    if mask is not None:
        pred, gt = pred * mask, gt * mask
    return (1 - lambda_dssim) * (pred - gt).abs().mean() + lambda_dssim * (1 - ssim(pred, gt))


def depth_normal_loss(rendered_normal: Tensor, depth_normal: Tensor, weight: Optional[Tensor] = None) -> Tensor:
    """Lc (2DGS): mean over all pixels of 1 - N_rendered · N_from_depth, where the depth normal is
    already multiplied by the (detached) alpha, as in 2DGS `train.py`; `weight` [H,W] (e.g.
    `depth_edge_weight`) multiplies each pixel's term, the mean staying over all pixels."""
    err = 1 - (rendered_normal * depth_normal).sum(-1)
    return (err if weight is None else err * weight).mean()


def depth_edge_weight(depth_normal: Tensor, ray_dirs: Tensor, min_cos: float) -> Tensor:
    """1 [H,W] where the depth normal [H,W,3] (any length) makes |cos| >= `min_cos` with the unit
    view ray [H,W,3], else 0 (no gradient): the central differences of a depth map across a depth
    jump (an object's outline against the ground behind it) give a normal nearly perpendicular to
    the ray, and Lc there would pull the two sides into one surface. A surface seen at that grazing
    angle (a ground from a low camera) is left out too. A pixel without a depth normal (zero alpha)
    keeps weight 1."""
    with torch.no_grad():
        length = depth_normal.norm(dim=-1)
        cos = (depth_normal * ray_dirs).sum(-1).abs() / length.clamp_min(1e-12)
        return ((cos >= min_cos) | (length < 1e-8)).to(depth_normal.dtype)


def normal_prior_loss(rendered_normal: Tensor, prior_normal: Tensor, valid: Tensor) -> Tensor:
    """Ln = 1 - N · Ñ averaged over the pixels with weight `valid` [H,W] (1 where a prior is present,
    inside the mask; or a per-pixel confidence there); 0 if none."""
    err = (1 - (rendered_normal * prior_normal).sum(-1)) * valid
    return err.sum() / valid.sum().clamp_min(1e-8)


def distortion_loss(distortion: Tensor) -> Tensor:
    """Ld: the mean of the rendered 2DGS distortion map."""
    return distortion.mean()


def opacity_entropy(opacities: Tensor) -> Tensor:
    """SuGaR's opacity entropy: the mean of -(a log a + (1 - a) log(1 - a)) over the opacities [N], lowest
    at 0 and 1, so half-transparent surfels turn opaque or vanish."""
    a = opacities.clamp(1e-6, 1 - 1e-6)
    return -(a * torch.log(a) + (1 - a) * torch.log(1 - a)).mean()


def psnr(pred: Tensor, gt: Tensor) -> Tensor:
    """PSNR (dB) of images in [0,1]; the prediction is clamped to [0,1] first."""
    mse = ((pred.clamp(0, 1) - gt) ** 2).mean()
    return -10 * torch.log10(mse.clamp_min(1e-10))
