"""The learned sky (`background_mode sky`): directions through the pixel centres, a fitted sky
gradient, the model compositing it behind the surfels, and the sky alpha term from the prior."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from sugar2d_method.stage1.sky import SkyBackground, ray_directions, sky_alpha_loss, sky_labels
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


def _sky_above(h: int, w: int, rows: int) -> torch.Tensor:
    """A prior depth [h,w,1]: none (beyond the far limit) in the top `rows`, 2.0 below."""
    depth = torch.full((h, w, 1), 2.0)
    depth[:rows] = 0.0
    return depth


def test_sky_labels_leave_out_the_edge_and_views_without_a_prior():
    target, weight = sky_labels(_sky_above(12, 10, 5), margin_px=2)
    assert torch.equal(target[:5], torch.zeros(5, 10)) and torch.equal(target[5:], torch.ones(7, 10))
    # rows 3-4 (sky) and 5-6 (prior) lie within 2 px of the edge
    assert torch.equal(weight[3:7], torch.zeros(4, 10))
    assert torch.equal(weight[:3], torch.ones(3, 10)) and torch.equal(weight[7:], torch.ones(5, 10))
    _, weight0 = sky_labels(_sky_above(12, 10, 5), margin_px=0)
    assert torch.equal(weight0, torch.ones(12, 10))
    # a view whose fit failed (no prior depth anywhere) says nothing about the sky
    _, none = sky_labels(torch.zeros(12, 10, 1), margin_px=2)
    assert float(none.sum()) == 0.0
    # a view without sky: alpha 1 everywhere
    target, weight = sky_labels(torch.ones(12, 10, 1), margin_px=2)
    assert torch.equal(target, torch.ones(12, 10)) and torch.equal(weight, torch.ones(12, 10))


def test_sky_alpha_loss_pushes_alpha_to_the_labels():
    target, weight = sky_labels(_sky_above(12, 10, 5), margin_px=2)
    alpha = torch.full((12, 10, 1), 0.5, requires_grad=True)
    loss = sky_alpha_loss(alpha, target, weight)
    assert abs(float(loss) - float(np.log(2.0))) < 1e-5  # BCE at 0.5
    loss.backward()
    g = alpha.grad[..., 0]
    assert (g[:3] > 0).all() and (g[7:] < 0).all() and torch.equal(g[3:7], torch.zeros(4, 10))
    perfect = torch.cat([torch.zeros(5, 10, 1), torch.ones(7, 10, 1)])
    assert float(sky_alpha_loss(perfect, target, weight)) < 1e-3


def test_model_sky_alpha_term_clears_the_prior_s_sky():
    cams = _cameras()
    batch = {"image": torch.zeros(H, W, 3, dtype=torch.uint8), "prior_depth": _sky_above(H, W, H // 2)}
    model = _model(metadata={"prior_views": lambda: []}, background_mode="sky", lambda_sky_alpha=1.0, sky_alpha_margin_px=1)
    model.train()
    with torch.no_grad():
        model.gauss_params["opacities"].fill_(1.0)
        model.gauss_params["scales"].add_(1.0)  # surfels cover the whole view
    opt = torch.optim.Adam([model.gauss_params["opacities"]], lr=0.2)
    def alpha_halves() -> tuple:
        a = model.get_outputs(cams[0:1])["accumulation"][..., 0].detach()
        return float(a[: H // 2 - 1].mean()), float(a[H // 2 + 1 :].mean())
    top0, bottom0 = alpha_halves()
    for _ in range(60):
        opt.zero_grad()
        losses = model.get_loss_dict(model.get_outputs(cams[0:1]), batch)
        losses["sky_alpha"].backward()
        opt.step()
    top, bottom = alpha_halves()
    assert top0 > 0.99 and bottom0 > 0.99
    assert top < 0.3 and bottom > 0.7  # surfels that cover both halves stay where the prior has a depth
    assert "sky_alpha" not in _model(background_mode="sky").get_loss_dict(model.get_outputs(cams[0:1]), batch)
    with pytest.raises(ValueError, match="lambda_sky_alpha: the sky alpha term needs background_mode 'sky'"):
        _model(metadata={"prior_views": lambda: []}, lambda_sky_alpha=0.05)
    with pytest.raises(ValueError, match="lambda_sky_alpha need prior maps"):
        _model(background_mode="sky", lambda_sky_alpha=0.05)  # the datamanager serves no priors
