"""Per-image prior depth scale against SfM points, robust to points the view does not see."""

from __future__ import annotations

import numpy as np
import pytest

from sugar2d_method.priors.scale_align import fit_depth_scale


def test_scale_recovered_despite_occluded_points():
    rng = np.random.default_rng(0)
    w, h = 64, 48
    K = np.array([[40.0, 0, w / 2], [0, 40.0, h / 2], [0, 0, 1]])
    true_depth = np.full((h, w), 2.0)
    prior = true_depth / 1.7  # the network's depth is off by an unknown factor 1.7
    u, v = rng.uniform(0, w, 400), rng.uniform(0, h, 400)
    z = np.full(400, 2.0)
    z[:240] = rng.uniform(2.3, 4.0, 240)  # 60 % behind the visible surface (seen by other views only)
    z[240:] *= 1 + 0.005 * rng.standard_normal(160)
    points = np.stack([(u - w / 2) / 40 * z, (v - h / 2) / 40 * z, z], axis=1)
    fit = fit_depth_scale(prior, K, np.eye(4), points)
    assert fit.points == 400 and 150 <= fit.inliers <= 170
    assert fit.scale == pytest.approx(1.7, rel=0.01)
    assert fit.residual < 0.01
    assert np.median(z / prior[0, 0]) > 1.7 * 1.1  # a plain median would be far off


def test_too_few_points():
    with pytest.raises(ValueError, match="only 0 SfM points"):
        fit_depth_scale(np.ones((4, 4)), np.eye(3), np.eye(4), np.array([[0.0, 0, -1]]))


def test_disparity_scale_and_shift_recovered_despite_occluded_points():
    from sugar2d_method.priors.scale_align import fit_disparity_affine

    rng = np.random.default_rng(1)
    w, h = 64, 48
    K = np.array([[40.0, 0, w / 2], [0, 40.0, h / 2], [0, 0, 1]])
    xs, ys = np.meshgrid(np.arange(w), np.arange(h))
    true_depth = 2.0 + xs / w  # a slanted plane from 2 to 3
    a, b = 0.8, 0.15  # the network's disparity d relates to depth by 1/z = a d + b
    disparity = (1 / true_depth - b) / a
    u, v = rng.uniform(0, w, 400), rng.uniform(0, h, 400)
    z = true_depth[v.astype(int), u.astype(int)].copy()
    z[:200] *= rng.uniform(1.15, 2.0, 200)  # half behind the visible surface
    z[200:] *= 1 + 0.003 * rng.standard_normal(200)
    points = np.stack([(u - w / 2) / 40 * z, (v - h / 2) / 40 * z, z], axis=1)
    fit = fit_disparity_affine(disparity, K, np.eye(4), points)
    assert fit.scale == pytest.approx(a, rel=0.03) and fit.shift == pytest.approx(b, abs=0.01)
    assert 190 <= fit.inliers <= 215 and fit.residual < 0.005


def test_far_limit_from_the_view_points():
    from sugar2d_method.priors.scale_align import far_limit

    z = np.linspace(1.0, 2.0, 101)
    points = np.stack([np.zeros_like(z), np.zeros_like(z), z], axis=1)
    K = np.array([[10.0, 0, 5], [0, 10.0, 5], [0, 0, 1]])
    assert far_limit((10, 10), K, np.eye(4), points, 3.0) == pytest.approx(3.0 * 1.95)
    assert far_limit((10, 10), K, np.eye(4), points, 0.0) == float("inf")
