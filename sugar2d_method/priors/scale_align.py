"""Per-image scale correction of a monocular depth map against SfM points (paper §2.1).

The SfM points are projected into the view; where a point lands on a pixel with a prior depth d and
has camera depth z > 0, the ratio z / d is one scale estimate. Points that this view does not see
(behind the visible surface) all give ratios above the true scale, so a plain median is biased
upwards on closed objects. The scale is therefore the mode of log(z / d) (a Gaussian kernel density
of bandwidth `BANDWIDTH` on a fine grid), refined by the median of the ratios within `INLIER_LOG` of
that mode.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

MIN_POINTS = 10  # fewer usable SfM points than this in a view: the scale is not trusted
BANDWIDTH = 0.02  # kernel width in log-scale (2 %)
INLIER_LOG = 0.05  # ratios within 5 % of the mode refine it


@dataclass
class ScaleFit:
    scale: float  # multiply the prior depth by this
    points: int  # SfM points that project onto valid prior pixels
    inliers: int  # of those, within INLIER_LOG of the mode
    residual: float  # median |log(z_sfm / (scale d_prior))| of the inliers


def fit_depth_scale(depth: np.ndarray, K: np.ndarray, w2c: np.ndarray, points: np.ndarray) -> ScaleFit:
    """Scale of a prior depth map [H,W] against SfM points [M,3] (see the module docstring); raises
    ValueError when fewer than MIN_POINTS points project onto valid prior pixels."""
    h, w = depth.shape
    cam = points @ w2c[:3, :3].T + w2c[:3, 3]
    z = cam[:, 2]
    front = z > 1e-6
    cam, z = cam[front], z[front]
    px = cam @ K.T
    u, v = px[:, 0] / z, px[:, 1] / z
    inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
    cols, rows = u[inside].astype(np.int64), v[inside].astype(np.int64)
    d = depth[rows, cols]
    ok = np.isfinite(d) & (d > 0)
    if ok.sum() < MIN_POINTS:
        raise ValueError(f"only {int(ok.sum())} SfM points project onto the prior depth (need {MIN_POINTS})")
    log_ratios = np.log(z[inside][ok] / d[ok])
    log_scale = robust_log_scale(log_ratios)
    near = np.abs(log_ratios - log_scale) < INLIER_LOG
    residual = float(np.median(np.abs(log_ratios[near] - log_scale))) if near.any() else float("nan")
    return ScaleFit(float(np.exp(log_scale)), int(ok.sum()), int(near.sum()), residual)


def robust_log_scale(log_ratios: np.ndarray) -> float:
    """The refined mode of `log_ratios` (see the module docstring)."""
    grid = np.linspace(log_ratios.min(), log_ratios.max(), 512)
    density = np.zeros_like(grid)
    for chunk in np.array_split(log_ratios, max(1, len(log_ratios) // 4096)):
        density += np.exp(-0.5 * ((grid[:, None] - chunk[None]) / BANDWIDTH) ** 2).sum(axis=1)
    mode = grid[np.argmax(density)]
    near = log_ratios[np.abs(log_ratios - mode) < INLIER_LOG]
    return float(np.median(near) if len(near) else mode)
