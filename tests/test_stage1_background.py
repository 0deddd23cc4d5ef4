"""Training background: fixed or random per step, and the target composited over it."""

import torch

import pytest

from sugar2d_method.stage1.background import (composite_target, loss_target, mask_boundary_band, step_background,
                                              uses_random_background)


def test_fixed_background_is_returned_unchanged():
    fixed = torch.tensor([0.0, 0.0, 0.0])
    assert step_background(fixed, False, seed=0, step=5) is fixed


def test_random_background_is_seeded_by_seed_and_step():
    fixed = torch.zeros(3)
    a, b = step_background(fixed, True, 0, 5), step_background(fixed, True, 0, 5)
    assert torch.equal(a, b) and ((a >= 0) & (a <= 1)).all()
    assert not torch.equal(a, step_background(fixed, True, 0, 6))
    assert not torch.equal(a, step_background(fixed, True, 1, 5))


def test_rgba_target_uses_alpha_and_ignores_the_mask():
    image = torch.zeros(2, 2, 4, dtype=torch.uint8)
    image[0, 0] = torch.tensor([255, 0, 0, 255])
    image[0, 1] = torch.tensor([255, 0, 0, 0])
    image[1, 0] = torch.tensor([255, 0, 0, 51])  # alpha 0.2
    bg = torch.tensor([0.0, 0.5, 1.0])
    out = composite_target(image, bg, mask=torch.ones(2, 2, 1, dtype=torch.bool))
    assert torch.allclose(out[0, 0], torch.tensor([1.0, 0, 0]))
    assert torch.allclose(out[0, 1], bg)
    assert torch.allclose(out[1, 0], 0.2 * torch.tensor([1.0, 0, 0]) + 0.8 * bg)


def test_rgb_target_takes_the_background_outside_the_mask_only():
    image = torch.full((2, 3, 3), 0.25)
    mask = torch.tensor([[True, False, True], [False, True, True]])[..., None]
    bg = torch.tensor([0.9, 0.1, 0.4])
    out = composite_target(image, bg, mask)
    assert torch.allclose(out[mask[..., 0]], torch.full((4, 3), 0.25))
    assert torch.allclose(out[~mask[..., 0]], bg.expand(2, 3))
    assert torch.equal(composite_target(image, bg, None), image)


def test_auto_background_is_random_only_for_masked_scenes():
    assert uses_random_background("auto", {"has_masks": True})
    assert not uses_random_background("auto", {"has_masks": False}) and not uses_random_background("auto", {})
    assert uses_random_background("random", {}) and not uses_random_background("fixed", {"has_masks": True})
    with pytest.raises(ValueError, match="background_mode"):
        uses_random_background("white", {})


def test_mask_boundary_band_covers_the_pixels_within_px_of_the_edge():
    mask = torch.zeros(9, 10, 1, dtype=torch.bool)
    mask[2:7, 3:8] = True  # a 5x5 square
    band = mask_boundary_band(mask, 1)[..., 0]
    want = torch.zeros(9, 10, dtype=torch.bool)
    want[1:8, 2:9] = True  # one pixel around the square's edge, both sides
    want[3:6, 4:7] = False  # the inner 3x3 is more than one pixel from the outside
    assert torch.equal(band, want)
    assert mask_boundary_band(mask, 2)[..., 0].sum() > band.sum()
    assert not mask_boundary_band(mask, 0).any()
    assert not mask_boundary_band(torch.ones(5, 5, 1), 1).any()  # no edge inside the image


def test_loss_target_hands_the_band_to_the_render_only_under_a_random_background():
    mask = torch.zeros(8, 8, 1)
    mask[2:6, 2:6] = 1
    image = torch.full((8, 8, 3), 0.25)
    render = torch.rand(8, 8, 3, requires_grad=True)
    bg = torch.tensor([0.9, 0.1, 0.5])
    batch, outputs = {"image": image, "mask": mask}, {"rgb": render, "background": bg}
    target = loss_target(batch, outputs, torch.zeros(3), True, "cpu", 1)
    band = mask_boundary_band(mask, 1)
    assert torch.equal(target[band[..., 0]], render.detach()[band[..., 0]])
    assert not target.requires_grad
    inside, outside = ~band[..., 0] & (mask[..., 0] > 0), ~band[..., 0] & (mask[..., 0] == 0)
    assert torch.allclose(target[inside], image[inside]) and torch.allclose(target[outside], bg.expand(int(outside.sum()), 3))
    plain = composite_target(image, bg, mask)
    assert torch.equal(loss_target(batch, outputs, torch.zeros(3), True, "cpu", 0), plain)
    assert torch.equal(loss_target(batch, outputs, torch.zeros(3), False, "cpu", 1), image)  # fixed: the whole image
    rgba = {"image": torch.cat([image, mask], -1), "mask": mask}
    assert torch.equal(loss_target(rgba, outputs, torch.zeros(3), True, "cpu", 1), composite_target(rgba["image"], bg))
