"""Training background: fixed or random per step, and the target composited over it."""

import torch

import pytest

from sugar2d_method.stage1.background import composite_target, step_background, uses_random_background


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
