"""Training background: a fixed colour (2DGS's default) or a random colour per step.

With a random background (2DGS `--random_background`, nerfstudio splatfacto's default), both the
render and the target are composited over the same colour drawn for that step. The target is the
image over the colour where the image's alpha (RGBA) or else the scene mask says "background";
an image with neither is left as is, so the model must cover every pixel opaquely. Against a fixed
black background, dark object regions and black "background" surfels are indistinguishable; a
random colour makes the silhouette and the empty space visible to the photometric loss.
"""

from __future__ import annotations

from typing import Dict, Optional

import torch
from torch import Tensor


def uses_random_background(mode: str, metadata: dict) -> bool:
    """Whether training draws a random background: "random", "fixed", or "auto" = random iff the
    dataset has masks (`metadata["has_masks"]`, set by the sugar2d datamanager): nerfstudio masks mark
    what is not the scene, so masked-out pixels become empty space instead of black scene content."""
    if mode not in ("auto", "fixed", "random"):
        raise ValueError(f"background_mode: expected 'auto', 'fixed' or 'random', got {mode!r}")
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
