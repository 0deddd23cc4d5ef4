"""Stage-1 loss terms against hand-computed values, on plain tensors and on tiny renders."""

from __future__ import annotations

import math

import pytest
import torch

from rasterizer_cuda import normal_from_depth, rasterize_surfels
from sugar2d_method.stage1.losses import (depth_edge_weight, depth_normal_loss, distortion_loss, normal_prior_loss,
                                          opacity_entropy, photometric_loss, ssim)
from sugar2d_method.stage1.sky import ray_directions


def test_ssim_and_photometric_loss():
    g = torch.Generator().manual_seed(0)
    img = torch.rand(16, 20, 3, generator=g)
    assert float(ssim(img, img)) == pytest.approx(1.0, abs=1e-6)
    assert float(ssim(img, 1 - img)) < 0.5
    flat = torch.full((16, 20, 3), 0.4)
    assert float(photometric_loss(flat + 0.1, flat, 0.0)) == pytest.approx(0.1, abs=1e-6)
    d = float(1 - ssim(flat + 0.1, flat))
    assert float(photometric_loss(flat + 0.1, flat, 0.2)) == pytest.approx(0.8 * 0.1 + 0.2 * d, abs=1e-6)
    mask = torch.zeros(16, 20, 1)
    mask[:8] = 1
    assert float(photometric_loss(flat + 0.1, flat, 0.0, mask)) == pytest.approx(0.05, abs=1e-6)


def test_normal_losses_by_hand():
    n = torch.zeros(4, 5, 3)
    n[..., 2] = -0.5  # alpha 0.5 times the unit normal
    prior = torch.zeros(4, 5, 3)
    prior[..., 2] = -1.0
    valid = torch.ones(4, 5)
    valid[0] = 0
    assert float(normal_prior_loss(n, prior, valid)) == pytest.approx(0.5)
    prior[1, 0] = torch.tensor([0.0, 1.0, 0.0])  # perpendicular at one valid pixel: error 1 there
    assert float(normal_prior_loss(n, prior, valid)) == pytest.approx((14 * 0.5 + 1.0) / 15)
    assert float(normal_prior_loss(n, prior, torch.zeros(4, 5))) == 0.0
    assert float(depth_normal_loss(n, n)) == pytest.approx(0.75)
    assert float(distortion_loss(torch.arange(6.0).reshape(2, 3, 1))) == pytest.approx(2.5)


def _flat_surfel_render(opacity: float):
    K = torch.tensor([[8.0, 0, 4], [0, 8.0, 4], [0, 0, 1]])
    out = rasterize_surfels(torch.tensor([[0.0, 0, 2]]), torch.tensor([[1.0, 0, 0, 0]]), torch.tensor([[100.0, 100.0]]),
                            torch.tensor([opacity]), torch.ones(1, 3), torch.eye(4), K, 8, 8)
    return out, K


def test_normal_prior_on_a_tiny_render():
    out, _ = _flat_surfel_render(0.5)
    assert torch.allclose(out.alpha, torch.full_like(out.alpha, 0.5), atol=1e-4)
    prior = torch.zeros(8, 8, 3)
    prior[..., 2] = -1.0  # facing the camera, identity camera: camera frame = world frame
    assert float(normal_prior_loss(out.normal.detach(), prior, torch.ones(8, 8))) == pytest.approx(0.5, abs=1e-4)


def test_depth_normal_consistency_on_a_tiny_render():
    out, K = _flat_surfel_render(0.5)
    depth_normal = normal_from_depth(out.depth_median, torch.eye(4), K) * out.alpha.detach()
    # interior 6x6 pixels: 1 - 0.5 * 0.5; 1-pixel border: the depth normal is 0, error 1
    assert float(depth_normal_loss(out.normal.detach(), depth_normal)) == pytest.approx((36 * 0.75 + 28) / 64, abs=1e-4)


def test_depth_edge_weight_leaves_out_a_depth_jump_only():
    """A wall at z = 2 with a step to z = 4 half way across: the depth normal beside the step (central
    differences across it) is nearly perpendicular to the rays and gets weight 0; the flat parts, a
    plane tilted 45 degrees (up to 70 degrees from the rays) and pixels without a depth normal keep 1."""
    K = torch.tensor([[16.0, 0, 8], [0, 16.0, 8], [0, 0, 1]], dtype=torch.float64)
    rays = ray_directions(torch.eye(3, dtype=torch.float64), K, 16, 16)
    step = torch.full((16, 16, 1), 2.0, dtype=torch.float64)
    step[:, 8:] = 4.0
    normal = normal_from_depth(step, torch.eye(4, dtype=torch.float64), K)
    weight = depth_edge_weight(normal, rays, 0.25)
    inner = weight[1:-1]  # normal_from_depth leaves the image border at 0
    assert torch.all(inner[:, 7:9] == 0) and torch.all(inner[:, 1:7] == 1) and torch.all(inner[:, 9:-1] == 1)
    assert torch.all(weight[0] == 1) and torch.all(weight[:, 0] == 1)  # no depth normal: kept
    ys, xs = torch.meshgrid(torch.arange(16.0, dtype=torch.float64) + 0.5, torch.arange(16.0, dtype=torch.float64) + 0.5, indexing="ij")
    tilted = (2.0 / (1 + (xs - 8) / 16))[..., None]  # the plane z = 2 - x
    assert torch.all(depth_edge_weight(normal_from_depth(tilted, torch.eye(4, dtype=torch.float64), K), rays, 0.25)[1:-1, 1:-1] == 1)
    err = 1 - (normal * torch.tensor([0.0, 0.0, -1.0], dtype=torch.float64)).sum(-1)
    assert float(depth_normal_loss(torch.tensor([0.0, 0.0, -1.0], dtype=torch.float64).expand(16, 16, 3), normal, weight)) == \
        pytest.approx(float((err * weight).sum() / 256))


def test_opacity_entropy_is_lowest_at_zero_and_one():
    assert float(opacity_entropy(torch.tensor([0.0, 1.0, 1.0]))) < 1e-4
    assert float(opacity_entropy(torch.tensor([0.5]))) == pytest.approx(math.log(2.0), rel=1e-6)
    a = torch.tensor([0.3, 0.7], requires_grad=True)
    opacity_entropy(a).backward()
    assert a.grad[0] > 0 and a.grad[1] < 0  # descent pushes 0.3 to 0 and 0.7 to 1
