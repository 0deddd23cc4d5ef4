"""Stage-1 loss terms against hand-computed values, on plain tensors and on tiny renders."""

from __future__ import annotations

import math

import pytest
import torch

from rasterizer_cuda import normal_from_depth, rasterize_surfels
from sugar2d_method.stage1.losses import (depth_normal_loss, distortion_loss, normal_prior_loss, opacity_entropy,
                                          photometric_loss, ssim)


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


def test_opacity_entropy_is_lowest_at_zero_and_one():
    assert float(opacity_entropy(torch.tensor([0.0, 1.0, 1.0]))) < 1e-4
    assert float(opacity_entropy(torch.tensor([0.5]))) == pytest.approx(math.log(2.0), rel=1e-6)
    a = torch.tensor([0.3, 0.7], requires_grad=True)
    opacity_entropy(a).backward()
    assert a.grad[0] > 0 and a.grad[1] < 0  # descent pushes 0.3 to 0 and 0.7 to 1
