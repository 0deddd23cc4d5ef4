"""Per-image alignment of a monocular depth map against SfM points (paper §2.1).

The SfM points are projected into the view; where a point lands on a pixel with a prior value d and
has camera depth z > 0, it constrains the alignment. Points that this view does not see (behind the
visible surface) all lie deeper than the prior, so a least-squares or median fit is biased on closed
objects; both fits below therefore take the mode of the agreeing points:
- `fit_depth_scale` (metric or relative depth, z ≈ s·d): the mode of log(z / d) (a Gaussian kernel
  density of bandwidth `BANDWIDTH` on a fine grid), refined by the median of the ratios within
  `INLIER_LOG` of that mode;
- `fit_disparity_affine` (affine-invariant inverse depth, as Depth Anything or MiDaS predict:
  1/z ≈ a·d + b, fitted in inverse depth as MonoSDF and dn-splatter do): the (a, b) through two
  points that most points agree with to within `INLIER_LOG` in log depth (a deterministic
  RANSAC), refined by least squares on the relative error of those points.
`far_limit` bounds the aligned depth: beyond it (sky, far background) a prior means nothing.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Tuple

import numpy as np

MIN_POINTS = 10  # fewer usable SfM points than this in a view: the alignment is not trusted
BANDWIDTH = 0.02  # kernel width in log-scale (2 %)
INLIER_LOG = 0.05  # ratios within 5 % of the mode refine it
RANSAC_TRIALS = 256  # point pairs tried by the disparity fit
FAR_PERCENTILE = 95  # far_limit: this percentile of the view's SfM point depths ...
FAR_FACTOR = 3.0  # ... times this (default of `--far-factor`)


@dataclass
class ScaleFit:
    scale: float  # multiply the prior depth by this (for disparity: a of 1/z = a·d + b)
    points: int  # SfM points that project onto valid prior pixels
    inliers: int  # of those, within INLIER_LOG of the fit
    residual: float  # median |log(z_sfm / z_aligned)| of the inliers
    shift: float = 0.0  # b of 1/z = a·d + b (disparity fits only)


def project_points(depth: np.ndarray, K: np.ndarray, w2c: np.ndarray, points: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """Camera depths z of the SfM points [M,3] that land inside the view, and the prior value d at
    their pixels (only where the prior is valid: finite and > 0)."""
    h, w = depth.shape
    cam = points @ w2c[:3, :3].T + w2c[:3, 3]
    cam = cam[cam[:, 2] > 1e-6]
    z = cam[:, 2]
    px = cam @ K.T
    u, v = px[:, 0] / z, px[:, 1] / z
    inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
    d = depth[v[inside].astype(np.int64), u[inside].astype(np.int64)]
    ok = np.isfinite(d) & (d > 0)
    return z[inside][ok], d[ok]


def _enough(z: np.ndarray) -> None:
    if len(z) < MIN_POINTS:
        raise ValueError(f"only {len(z)} SfM points project onto the prior depth (need {MIN_POINTS})")


def fit_depth_scale(depth: np.ndarray, K: np.ndarray, w2c: np.ndarray, points: np.ndarray) -> ScaleFit:
    """Scale of a prior depth map [H,W] against SfM points [M,3] (see the module docstring); raises
    ValueError when fewer than MIN_POINTS points project onto valid prior pixels."""
    z, d = project_points(depth, K, w2c, points)
    _enough(z)
    log_ratios = np.log(z / d)
    log_scale = robust_log_scale(log_ratios)
    near = np.abs(log_ratios - log_scale) < INLIER_LOG
    residual = float(np.median(np.abs(log_ratios[near] - log_scale))) if near.any() else float("nan")
    return ScaleFit(float(np.exp(log_scale)), len(z), int(near.sum()), residual)


def robust_log_scale(log_ratios: np.ndarray) -> float:
    """The refined mode of `log_ratios` (see the module docstring)."""
    grid = np.linspace(log_ratios.min(), log_ratios.max(), 512)
    density = np.zeros_like(grid)
    for chunk in np.array_split(log_ratios, max(1, len(log_ratios) // 4096)):
        density += np.exp(-0.5 * ((grid[:, None] - chunk[None]) / BANDWIDTH) ** 2).sum(axis=1)
    mode = grid[np.argmax(density)]
    near = log_ratios[np.abs(log_ratios - mode) < INLIER_LOG]
    return float(np.median(near) if len(near) else mode)


def _log_error(a: float, b: float, z: np.ndarray, d: np.ndarray) -> np.ndarray:
    """|log(z · (a d + b))|, infinite where a d + b ≤ 0 (no finite depth)."""
    inv = a * d + b
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(inv > 0, np.abs(np.log(np.maximum(z * inv, 1e-30))), np.inf)


def fit_disparity_affine(disparity: np.ndarray, K: np.ndarray, w2c: np.ndarray, points: np.ndarray) -> ScaleFit:
    """(a, b) of 1/z = a·d + b for an affine-invariant disparity map [H,W] (see the module
    docstring); raises ValueError with fewer than MIN_POINTS usable points or no fit with a > 0."""
    z, d = project_points(disparity, K, w2c, points)
    _enough(z)
    rng = np.random.default_rng(0)
    pairs = rng.integers(0, len(z), size=(RANSAC_TRIALS, 2))
    best, best_count = None, 0
    for i, j in pairs:
        if abs(d[i] - d[j]) < 1e-9 * max(abs(d[i]), 1e-9):
            continue
        a = (1 / z[i] - 1 / z[j]) / (d[i] - d[j])
        b = 1 / z[i] - a * d[i]
        if not a > 0:
            continue
        count = int((_log_error(a, b, z, d) < INLIER_LOG).sum())
        if count > best_count:
            best, best_count = (a, b), count
    if best is None:
        raise ValueError("no disparity alignment with a positive scale agrees with the SfM points")
    a, b = best
    for _ in range(3):  # least squares of the relative error z (a d + b) - 1 on the agreeing points
        near = _log_error(a, b, z, d) < INLIER_LOG
        if near.sum() < 2:
            break
        A = np.stack([z[near] * d[near], z[near]], axis=1)
        (a_new, b_new), *_ = np.linalg.lstsq(A, np.ones(int(near.sum())), rcond=None)
        if not a_new > 0:
            break
        a, b = float(a_new), float(b_new)
    err = _log_error(a, b, z, d)
    near = err < INLIER_LOG
    residual = float(np.median(err[near])) if near.any() else float("nan")
    return ScaleFit(float(a), len(z), int(near.sum()), residual, float(b))


def far_limit(shape: Tuple[int, int], K: np.ndarray, w2c: np.ndarray, points: np.ndarray, factor: float) -> float:
    """`factor` × the FAR_PERCENTILE-th percentile depth of the SfM points inside the view (of all
    points in front of the camera when none is inside); inf for factor ≤ 0 or no point in front."""
    if factor <= 0:
        return float("inf")
    z, _ = project_points(np.ones(shape), K, w2c, points)
    if len(z) == 0:
        cam_z = points @ w2c[2, :3] + w2c[2, 3]
        z = cam_z[cam_z > 1e-6]
    return float(factor * np.percentile(z, FAR_PERCENTILE)) if len(z) else float("inf")
