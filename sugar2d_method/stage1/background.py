"""Training background: a fixed colour (2DGS's default) or a random colour per step.

With a random background (2DGS `--random_background`, nerfstudio splatfacto's default), both the
render and the target are composited over the same colour drawn for that step. The target is the
image over the colour where the image's alpha (RGBA) or else the scene mask says "background";
an image with neither is left as is, so the model must cover every pixel opaquely. Against a fixed
black background, dark object regions and black "background" surfels are indistinguishable; a
random colour makes the silhouette and the empty space visible to the photometric loss.

A binary mask is only right at pixel centres: a boundary pixel of a photo mixes object and
background, so compositing a random colour by the mask leaves the real fringe on one side of the
edge and a hard step on the other, which a renderer with soft edges cannot match without eroding
or growing the object. `loss_target` can take the pixels within a few of the mask's edge out of
the loss (their target becomes the detached render).
"""

from __future__ import annotations

from typing import Dict, Optional

import torch
import torch.nn.functional as F
from torch import Tensor


def uses_random_background(mode: str, metadata: dict) -> bool:
    """Whether training draws a random background: "random", "fixed", or "auto" = random iff the
    dataset has masks (`metadata["has_masks"]`, set by the sugar2d datamanager): nerfstudio masks mark
    what is not the scene, so masked-out pixels become empty space instead of black scene content."""
    if mode not in ("auto", "fixed", "random", "sky"):
        raise ValueError(f"background_mode: expected 'auto', 'fixed', 'random' or 'sky', got {mode!r}")
    return mode == "random" or (mode == "auto" and bool(metadata.get("has_masks", False)))


def step_background(fixed: Tensor, random: bool, seed: int, step: int) -> Tensor:
    """Background [3] for one training step: `fixed`, or uniform in [0,1]³ seeded by (seed, step) so a
    resumed run draws the same colours."""
    if not random:
        return fixed
    gen = torch.Generator().manual_seed(seed * 1000003 + step + 7)
    return torch.rand(3, generator=gen, dtype=fixed.dtype).to(fixed.device)


def composite_target(image: Tensor, background: Tensor, mask: Optional[Tensor] = None) -> Tensor:
    """Target RGB [H,W,3] from a batch image [H,W,3|4] (uint8 or float): RGBA composited by its alpha,
    else RGB replaced by `background` where `mask` [H,W,1] (bool or {0,1}) is 0."""
    img = image.float() / 255.0 if image.dtype == torch.uint8 else image.float()
    if img.shape[-1] == 4:
        return img[..., :3] * img[..., 3:] + background * (1 - img[..., 3:])
    if mask is None:
        return img
    m = mask.to(img.dtype)
    return img * m + background * (1 - m)


def training_target(batch: Dict, outputs: Optional[Dict], fixed: Tensor, random: bool, device) -> Tensor:
    """A model's target image for `batch`: over the step's background (training outputs carry it as
    "background"), else over `fixed`; the scene mask composites it only with a random background
    (with a fixed one the whole image is the target, as in 2DGS)."""
    background = outputs.get("background", fixed) if outputs is not None else fixed
    mask = batch.get("mask") if random else None
    return composite_target(batch["image"].to(device), background.to(device), None if mask is None else mask.to(device))


def mask_boundary_band(mask: Tensor, px: int) -> Tensor:
    """[H,W,1] bool: pixels within `px` (Chebyshev distance) of a pixel on the other side of the
    mask [H,W,1] (bool or {0,1}); all False for px <= 0."""
    if px <= 0:
        return torch.zeros_like(mask, dtype=torch.bool)
    m = mask.float()[..., 0][None, None]
    k = 2 * px + 1
    grown = F.max_pool2d(m, k, stride=1, padding=px)
    shrunk = -F.max_pool2d(-m, k, stride=1, padding=px)
    return (grown != shrunk)[0, 0][..., None]


def loss_target(batch: Dict, outputs: Dict, fixed: Tensor, random: bool, device, boundary_px: int) -> Tensor:
    """`training_target` for Lp, with the pixels within `boundary_px` of the mask's edge set to the
    detached render (no loss there) where a binary mask composites a random background; RGBA images
    (a real alpha) and fixed backgrounds are left as they are."""
    target = training_target(batch, outputs, fixed, random, device)
    if not random or boundary_px <= 0 or "mask" not in batch or batch["image"].shape[-1] == 4:
        return target
    band = mask_boundary_band(batch["mask"].to(device), boundary_px)
    return torch.where(band, outputs["rgb"].detach(), target)
