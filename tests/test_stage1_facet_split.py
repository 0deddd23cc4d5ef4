"""The facet split: each view's sagitta 2σ²κ of a surfel in pixels, and the densification splitting
the opaque surfels too flat for the surface under them whatever their gradient."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch import nn

from sugar2d_method.stage1.curvature import normal_curvature
from sugar2d_method.stage1.density import DensityConfig, DensityStats, densify_and_prune
from sugar2d_method.stage1.facet_split import facet_candidates, facet_split_mask, view_sagitta

K = torch.tensor([[100.0, 0, 32.0], [0, 100.0, 24.0], [0, 0, 1]])  # 64 x 48 px


def _sphere_normals(radius_px: float, h: int = 48, w: int = 64) -> tuple[np.ndarray, np.ndarray]:
    """Normals [H,W,3] of a sphere `radius_px` pixels in radius seen face-on (orthographic) at the image's centre."""
    y, x = np.mgrid[:h, :w] + 0.5
    dx, dy = (x - w / 2) / radius_px, (y - h / 2) / radius_px
    valid = dx ** 2 + dy ** 2 < 0.9
    nz = np.sqrt(np.clip(1 - dx ** 2 - dy ** 2, 0, None))
    return np.stack([dx, dy, -nz], -1) * valid[..., None], valid


def test_view_sagitta_in_the_views_pixels():
    kappa = torch.full((48, 64), 0.05 * np.sqrt(2))  # rad/px, as normal_curvature reads a sphere of 20 px
    viewmat = torch.eye(4)
    means = torch.tensor([[0.0, 0.0, 2.0],  # 2 deep: a pixel is 0.02 wide
                          [0.0, 0.0, 4.0],  # 4 deep: 0.04
                          [0.0, 0.0, -2.0],  # behind the camera
                          [5.0, 0.0, 2.0]])  # off the image
    scales = torch.tensor([[0.02, 0.01], [0.02, 0.04], [0.02, 0.02], [0.02, 0.02]])
    sagitta, sigma = view_sagitta(kappa, means, scales, viewmat, K)
    np.testing.assert_allclose(sigma.numpy(), [1.0, 1.0, 0.0, 0.0], rtol=1e-6)  # the larger scale, in px
    np.testing.assert_allclose(sagitta.numpy(), [0.1, 0.1, 0.0, 0.0], rtol=1e-6)  # 2 sigma^2 kappa


def test_sagitta_on_a_sphere_is_the_discs_departure():
    # a disc reaching 2 sigma on a sphere of radius R departs from it by (2 sigma)^2 / (2R) at its rim
    normal, valid = _sphere_normals(radius_px=30.0)
    kappa = torch.as_tensor(normal_curvature(normal, valid), dtype=torch.float32)
    sigma_px = 2.0
    means = torch.tensor([[0.0, 0.0, 1.0]])  # the image's centre, 1 deep: a pixel is 0.01 wide
    sagitta, _ = view_sagitta(kappa, means, torch.full((1, 2), sigma_px / 100.0), torch.eye(4), K)
    assert float(sagitta[0]) == pytest.approx((2 * sigma_px) ** 2 / (2 * 30.0), rel=0.1)


def test_facet_mask_wants_opaque_curved_and_not_too_small():
    sagitta = torch.tensor([0.3, 0.3, 0.05, 0.3])
    sigma = torch.tensor([1.0, 1.0, 1.0, 0.4])
    opacity = torch.tensor([0.9, 0.2, 0.9, 0.9])
    assert facet_split_mask(sagitta, sigma, opacity, 0.1, 0.5).tolist() == [True, False, False, False]


def _params(n: int) -> nn.ParameterDict:
    return nn.ParameterDict({
        "means": nn.Parameter(torch.tensor([[0.0, 0, 2], [0.1, 0, 2], [0.2, 0, 2]])[:n]),
        "scales": nn.Parameter(torch.full((n, 2), float(np.log(0.002)))),  # small: 2DGS would clone, not split
        "quats": nn.Parameter(torch.tensor([[1.0, 0, 0, 0]]).repeat(n, 1)),
        "features_dc": nn.Parameter(torch.zeros(n, 3)),
        "features_rest": nn.Parameter(torch.zeros(n, 15, 3)),
        "opacities": nn.Parameter(torch.full((n, 1), 2.0)),
    })


@pytest.mark.parametrize("threshold", [0.0, 0.1])
def test_densify_splits_the_flat_surfels_without_a_gradient(threshold):
    params = _params(3)
    opts = {k: torch.optim.Adam([p], lr=1e-3) for k, p in params.items()}
    stats = DensityStats(3)
    for _ in range(2):  # two views: a curved one, then a flat one (mean sagitta 0.2 / 0.05 / 0.0)
        sag = torch.tensor([0.4, 0.1, 0.0]) if _ == 0 else torch.zeros(3)
        stats.accumulate(torch.zeros(3, 2), torch.ones(3), 64, 48, facet=(sag, torch.ones(3)))
    cfg = DensityConfig(facet_sagitta_px=threshold)
    before = params["means"].detach().clone()
    facet = facet_candidates(params, stats, cfg)
    counts = densify_and_prune(params, opts, stats, cfg, 1.0, prune_opacity=True, size_prune=False,
                               generator=torch.Generator().manual_seed(0), facet=facet)
    if threshold == 0.0:  # off: 2DGS, nothing to do without a gradient
        assert facet is None
        assert counts == {"cloned": 0, "split": 0, "facet_split": 0, "pruned": 0} and len(params["means"]) == 3
        return
    assert counts == {"cloned": 0, "split": 0, "facet_split": 1, "pruned": 0}
    assert len(params["means"]) == 4
    torch.testing.assert_close(params["means"][:2], before[1:])  # the flat ones stay
    children = params["means"][2:].detach()
    assert (children[:, 2] - 2.0).abs().max() < 1e-6  # in the parent's plane (normal +z)
    torch.testing.assert_close(torch.exp(params["scales"][2:].detach()), torch.full((2, 2), 0.002 / 1.6))
    torch.testing.assert_close(torch.sigmoid(params["opacities"][2:].detach()), torch.full((2, 1), float(torch.sigmoid(torch.tensor(2.0)))))
