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
    assert counts == {"cloned": 1, "split": 1, "pruned": 1}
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


def _small_surfel_scene(n=6000, seed=0):
    g = torch.Generator().manual_seed(seed)
    means = (torch.rand(n, 3, generator=g) - 0.5) * 2
    means[:, 2] += 3
    quats = torch.randn(n, 4, generator=g)
    scales = torch.exp(torch.empty(n, 2).uniform_(np.log(5e-4), np.log(2e-2), generator=g))
    opac = 0.2 + 0.7 * torch.rand(n, generator=g)
    colors = torch.rand(n, 3, generator=g)
    K = torch.tensor([[180.0, 0, 100], [0, 180.0, 75], [0, 0, 1]])
    return means, quats, scales, opac, colors, torch.eye(4), K, torch.rand(150, 200, 3, generator=g)


@pytest.mark.parametrize("lowpass", ["2dgs", "none"])
def test_surfels_below_the_filter_size_get_no_densification_gradient_under_2dgs_filter(lowpass):
    """The reason for DensityStats' screen_std gate: with 2DGS's filter, a surfel whose largest screen
    std is below 1/√2 px has an exactly zero ray-splat gradient; without the filter it has a large one."""
    from rasterizer_cuda import rasterize_surfels
    from rasterizer_cuda.reference.surfel_math import largest_screen_std, projected_center, surfel_transform

    means, quats, scales, opac, colors, view, K, target = _small_surfel_scene()
    out = rasterize_surfels(means, quats, scales, opac, colors, view, K, 200, 150, near=0.2, far=100.0,
                            lowpass=lowpass, backend="torch")
    (out.rgb - target).abs().sum().backward()
    T, _ = surfel_transform(means, quats, scales, view, K)
    std = largest_screen_std(T, *projected_center(T))
    grad = out.means2d.grad.norm(dim=-1)
    small, large = (out.radii > 0) & (std < 0.7), (out.radii > 0) & (std > 0.75)
    assert small.sum() > 500 and large.sum() > 100
    if lowpass == "2dgs":
        assert float(grad[small].abs().max()) == 0.0
        assert float((grad[large] > 0).float().mean()) > 0.5  # the rest are hidden behind others
    else:
        assert float((grad[small] > 0).float().mean()) > 0.5
        assert float(grad[small].mean()) > 0.5 * float(grad[large].mean())  # what made densification run away


def test_density_stats_count_sub_filter_surfels_with_zero_gradient():
    stats = DensityStats(4)
    grads = torch.tensor([[1e-3, 0.0], [2e-3, 0.0], [3e-3, 0.0], [4e-3, 0.0]])
    stats.accumulate(grads, torch.tensor([1, 1, 1, 0]), 2, 2, screen_std=torch.tensor([0.5, 0.71, 2.0, 3.0]))
    assert torch.allclose(stats.grad_sum, torch.tensor([0.0, 2e-3, 3e-3, 0.0]))
    assert torch.equal(stats.count, torch.tensor([1.0, 1.0, 1.0, 0.0]))
