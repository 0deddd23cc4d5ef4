"""The curvature of a prior normal map (stage1/curvature.py)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.ndimage import binary_dilation, binary_erosion

from sugar2d_method.stage1.curvature import curvature_weights, normal_curvature
from tests.helpers import sphere_on_a_wall


def test_normal_curvature_measures_the_surface_not_the_priors_pixel_noise():
    view, sphere = sphere_on_a_wall(noise=0.1)
    kappa = normal_curvature(view.normal, view.depth > 0)
    inner = binary_erosion(sphere, iterations=10)
    # facing the camera, one pixel is 2 / 80 of the sphere's radius 0.5 along it: 0.05 rad
    assert np.median(kappa[inner]) == pytest.approx(2.0 / 80.0 / 0.5, rel=0.25)
    far = ~binary_dilation(sphere, iterations=10)
    assert np.median(kappa[far]) < 0.1 * np.median(kappa[inner])  # 0.1 rad of noise per pixel does not count
    assert (kappa[:, :4] == 0).all() and (kappa[-4:] == 0).all()  # the stencil leaves the image


def test_normal_curvature_is_zero_where_the_stencil_meets_a_pixel_without_a_prior():
    view, sphere = sphere_on_a_wall(noise=0.0)
    valid = view.depth > 0
    valid[30:40, 40:50] = False  # a hole in the prior, on the sphere
    kappa = normal_curvature(view.normal, valid)
    touched = ~valid
    for shift in (-4, 4):
        touched |= ~np.roll(valid, shift, axis=0) | ~np.roll(valid, shift, axis=1)
    assert (kappa[4:-4, 4:-4][touched[4:-4, 4:-4]] == 0).all()
    inner = binary_erosion(sphere, iterations=10) & ~touched
    assert inner.sum() > 100 and (kappa[inner] > 0.02).all()


def test_curvature_weights_have_mean_one_and_double_at_the_mean_curvature():
    kappa = np.array([[0.0, 0.1, 0.2], [0.2, 0.0, 9.0]])  # κ̄ = 0.1 over the valid pixels
    valid = np.array([[True, True, True], [True, True, False]])
    weights = curvature_weights(kappa, valid)
    assert weights[valid].mean() == pytest.approx(1.0)
    np.testing.assert_allclose(weights[0], [0.5, 1.0, 1.5])
    assert weights[1, 2] == 1.0  # not valid
    np.testing.assert_array_equal(curvature_weights(np.zeros((2, 3)), valid), np.ones((2, 3)))
