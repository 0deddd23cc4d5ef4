"""The learned sky (`background_mode sky`): directions through the pixel centres, a fitted sky
gradient, and the model compositing it behind the surfels."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from sugar2d_method.stage1.sky import SkyBackground, ray_directions
from tests.test_stage1_model import H, W, _cameras, _model


def test_ray_directions_are_unit_and_centred():
    K = torch.tensor([[20.0, 0, 12.0], [0, 20.0, 9.0], [0, 0, 1]])
    rot = torch.linalg.qr(torch.randn(3, 3, generator=torch.Generator().manual_seed(0)))[0]
    d = ray_directions(rot, K, 24, 18)
    assert d.shape == (18, 24, 3) and torch.allclose(d.norm(dim=-1), torch.ones(18, 24))
    # the principal point lies on the pixel corner between the 4 central pixels: their mean is the axis
    centre = d[8:10, 11:13].reshape(-1, 3).mean(0)
    assert torch.allclose(centre / centre.norm(), rot[:, 2], atol=1e-6)
    # +x in the image is the camera's x axis
    assert (d[9, 20] - d[9, 3]) @ rot[:, 0] > 0


def test_sky_starts_grey_and_fits_a_gradient():
    sky = SkyBackground(3)
    dirs = torch.nn.functional.normalize(torch.randn(500, 3, generator=torch.Generator().manual_seed(1)), dim=-1)
    assert torch.allclose(sky(dirs), torch.full((500, 3), 0.5))
    target = torch.stack([0.3 + 0.5 * dirs[:, 1].clamp_min(0), 0.5 + 0.2 * dirs[:, 1], 0.9 - 0.1 * dirs[:, 0]], -1)
    opt = torch.optim.Adam(sky.parameters(), lr=0.05)
    for _ in range(300):
        opt.zero_grad()
        loss = (sky(dirs) - target).abs().mean()
        loss.backward()
        opt.step()
    assert float(loss) < 0.02
    with pytest.raises(ValueError, match="sky_sh_degree"):
        SkyBackground(4)


def test_model_composites_the_sky_behind_the_surfels():
    model = _model(background_mode="sky")
    assert "sky" in model.get_param_groups()
    with torch.no_grad():
        model.sky.coeffs[0] = torch.tensor([1.0, -1.0, 0.0]) / 0.28209479177387814  # sky colour (1.5, -0.5 -> 0, 0.5)
    cams = _cameras()
    model.eval()
    out = model.get_outputs_for_camera(cams[0:1])
    a = out["accumulation"]
    sky = torch.tensor([1.0, 0.0, 0.5])  # clamped at 1 for display
    with torch.no_grad():
        model.gauss_params["opacities"].fill_(-30.0)  # no surfel left: the sky alone
    empty = model.get_outputs_for_camera(cams[0:1])
    assert torch.allclose(empty["rgb"], sky.expand(H, W, 3), atol=1e-5)
    assert float(empty["accumulation"].max()) < 1e-6 and float(a.max()) > 0.1
    # training sees the sky too, and its gradient reaches the coefficients where surfels leave light
    model = _model(background_mode="sky")
    model.train()
    out = model.get_outputs(cams[0:1])
    out["rgb"].sum().backward()
    assert model.sky.coeffs.grad is not None and float(model.sky.coeffs.grad.abs().sum()) > 0
    assert "sky" not in _model().get_param_groups()
