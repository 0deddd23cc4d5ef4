"""2DGS density control keeps parameters and Adam state consistent; clone/split/prune/reset rules."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch import nn

from rasterizer_cuda.reference.common import quat_to_rotmat
from sugar2d_method.stage1.density import (
    DensityConfig,
    DensityStats,
    append_surfels,
    densify_and_prune,
    keep_surfels,
    pixel_weights,
    reset_opacity,
    scene_extent,
)


def _params(n: int, scale: float = 0.005, opacity: float = 0.5) -> nn.ParameterDict:
    g = torch.Generator().manual_seed(0)
    return nn.ParameterDict({
        "means": nn.Parameter(torch.randn(n, 3, generator=g)),
        "scales": nn.Parameter(torch.full((n, 2), float(np.log(scale)))),
        "quats": nn.Parameter(torch.randn(n, 4, generator=g)),
        "features_dc": nn.Parameter(torch.randn(n, 3, generator=g)),
        "features_rest": nn.Parameter(torch.zeros(n, 15, 3)),
        "opacities": nn.Parameter(torch.full((n, 1), float(np.log(opacity / (1 - opacity))))),
    })


def _optimizers(params: nn.ParameterDict) -> dict:
    opts = {k: torch.optim.Adam([p], lr=1e-2) for k, p in params.items()}
    loss = sum((p ** 2).sum() for p in params.values())
    loss.backward()
    for o in opts.values():
        o.step()
    return opts


def _assert_consistent(params, opts):
    for name, p in params.items():
        group_param = opts[name].param_groups[0]["params"][0]
        assert group_param is p
        state = opts[name].state[p]
        assert state["exp_avg"].shape == p.shape and state["exp_avg_sq"].shape == p.shape


def test_keep_and_append_remap_adam_state():
    params = _params(6)
    opts = _optimizers(params)
    before = opts["means"].state[params["means"]]["exp_avg"].clone()
    keep = torch.tensor([True, False, True, True, False, True])
    keep_surfels(params, opts, keep)
    _assert_consistent(params, opts)
    torch.testing.assert_close(opts["means"].state[params["means"]]["exp_avg"], before[keep])
    append_surfels(params, opts, {k: torch.ones(2, *p.shape[1:]) for k, p in params.items()})
    _assert_consistent(params, opts)
    assert params["means"].shape == (6, 3)
    assert (opts["means"].state[params["means"]]["exp_avg"][4:] == 0).all()
    # the optimizer still trains the new tensors
    params["means"].grad = torch.ones_like(params["means"])
    old = params["means"].detach().clone()
    opts["means"].step()
    assert not torch.equal(old, params["means"].detach())


def test_reset_opacity_caps_and_zeroes_state():
    params = _params(4, opacity=0.9)
    opts = _optimizers(params)
    reset_opacity(params, opts, 0.01)
    _assert_consistent(params, opts)
    torch.testing.assert_close(torch.sigmoid(params["opacities"]), torch.full((4, 1), 0.01))
    assert (opts["opacities"].state[params["opacities"]]["exp_avg"] == 0).all()
    assert (opts["means"].state[params["means"]]["exp_avg"] != 0).any()


def test_clone_split_prune_rules():
    cfg = DensityConfig()
    extent = 1.0
    params = _params(5, scale=0.005)
    with torch.no_grad():
        params["scales"][3:] = float(np.log(0.05))  # 3, 4: large (> 1% of the extent)
        params["opacities"][2] = -6.0  # 2: transparent (opacity < 0.05), cold
    opts = _optimizers(params)
    stats = DensityStats(5)
    grads = torch.tensor([[3e-4 / 32, 0], [1e-6, 0], [0, 0], [0, 3e-4 / 24], [0, 0]])  # pixel-space, 64x48 image
    stats.accumulate(grads, torch.tensor([1, 1, 1, 1, 1]), 64, 48)
    means_before, quats3 = params["means"].detach().clone(), params["quats"].detach()[3].clone()
    scales3 = torch.exp(params["scales"].detach()[3])
    counts = densify_and_prune(params, opts, stats, cfg, extent, prune_opacity=True, size_prune=False,
                               generator=torch.Generator().manual_seed(0))
    assert counts == {"cloned": 1, "split": 1, "facet_split": 0, "pruned": 1}
    _assert_consistent(params, opts)
    # kept originals 0, 1, 4; the clone of 0; two children of 3
    assert params["means"].shape[0] == 6
    torch.testing.assert_close(params["means"][:3], means_before[[0, 1, 4]])
    torch.testing.assert_close(params["means"][3], means_before[0])
    children = params["means"][4:].detach()
    R = quat_to_rotmat(quats3[None])[0]
    offset = children - means_before[3]
    assert (offset @ R[:, 2]).abs().max() < 1e-6  # in the surfel plane
    assert offset.norm(dim=-1).min() > 0
    torch.testing.assert_close(torch.exp(params["scales"].detach()[4:]), (scales3 / 1.6).expand(2, 2))
    assert stats.grad_sum.shape == (6,) and stats.count.sum() == 0


def test_size_prune_and_opacity_pause():
    params = _params(3, scale=0.005, opacity=0.02)
    with torch.no_grad():
        params["scales"][0] = float(np.log(0.2))
        params["opacities"][0] = 3.0
    opts = _optimizers(params)
    stats = DensityStats(3)
    densify_and_prune(params, opts, stats, DensityConfig(), 1.0, prune_opacity=False, size_prune=False,
                      generator=torch.Generator())
    assert params["means"].shape[0] == 3
    densify_and_prune(params, opts, stats, DensityConfig(), 1.0, prune_opacity=False, size_prune=True,
                      generator=torch.Generator())
    assert params["means"].shape[0] == 2  # the surfel wider than 10% of the extent
    densify_and_prune(params, opts, stats, DensityConfig(), 1.0, prune_opacity=True, size_prune=True,
                      generator=torch.Generator())
    assert params["means"].shape[0] == 0


def test_scene_extent_is_2dgs():
    centers = torch.tensor([[1.0, 0, 0], [-1.0, 0, 0], [0, 2.0, 0]])
    mean = centers.mean(0)
    assert scene_extent(centers) == pytest.approx(1.1 * float((centers - mean).norm(dim=1).max()))


def test_pixel_weights_look_up_the_surfel_centres_pixel():
    weight_map = torch.arange(12, dtype=torch.float32).reshape(3, 4)  # H=3, W=4
    K = torch.tensor([[2.0, 0, 2.0], [0, 2.0, 1.5], [0, 0, 1]])
    viewmat = torch.eye(4)
    viewmat[2, 3] = 1.0  # the camera 1 behind the origin
    means = torch.tensor([[0.0, 0.0, 0.0],  # pixel (2, 1.5) -> row 1, col 2
                          [-0.9, -0.7, 0.0],  # pixel (0.2, 0.1) -> row 0, col 0
                          [0.0, 0.0, -2.0],  # behind the camera
                          [5.0, 0.0, 0.0]])  # off the image
    np.testing.assert_allclose(pixel_weights(weight_map, means, viewmat, K).numpy(), [6.0, 0.0, 1.0, 1.0])


def test_accumulate_weights_each_views_gradient_norm():
    stats, weighted = DensityStats(3), DensityStats(3)
    grad = torch.tensor([[3.0, 4.0], [1.0, 0.0], [0.0, 2.0]])
    radii = torch.tensor([1, 1, 0])
    stats.accumulate(grad, radii, 2, 2)
    weighted.accumulate(grad, radii, 2, 2, weights=torch.tensor([2.0, 0.5, 3.0]))
    np.testing.assert_allclose(stats.grad_sum.numpy(), [5.0, 1.0, 0.0])
    np.testing.assert_allclose(weighted.grad_sum.numpy(), [10.0, 0.5, 0.0])
    np.testing.assert_array_equal(weighted.count.numpy(), [1, 1, 0])
