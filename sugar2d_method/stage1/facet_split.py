"""Splitting the surfels that are too flat for the surface under them (not in 2DGS or the paper).

A surfel is a flat disc. On a surface of curvature κ a disc reaching a = 2σ from its centre (σ its
larger scale) departs from the surface at its rim by the sagitta a²κ/2 = 2σ²κ, and the photometric
fit of such discs puts a convex surface inside the truth and a concave one outside (benchmarks/
RESULTS.md, surface bias: the signed offset by curvature). 2DGS splits only a surfel whose
view-space gradient is high, which an object stops giving once it is fitted; this split follows
the surface's shape instead.

In each training view, κ at a surfel is the curvature of the view's prior normals at its centre's
pixel, in radians per pixel: the surface's curvature in 1/pixel there. `curvature.normal_curvature`
is the normals' gradient norm, sqrt(k1² + k2²), so κ is that over √2, the principal curvatures' rms
(1/R on a sphere of R pixels, 1/(√2 R) on a cylinder). σ is measured in that view's pixels (σ f / z),
so the sagitta 2σ²κ is in pixels. Both are
averaged over the views that see the surfel between two densifications (`DensityStats`). An
opaque surfel whose mean sagitta exceeds `facet_sagitta_px` and whose mean σ is at least
`facet_min_sigma_px` is split as 2DGS splits (two children in its plane with its opacity, scales
/ 1.6), which a few densifications repeat until its children are flat enough or small enough.
"""

from __future__ import annotations

from typing import Tuple

import numpy as np
import torch
from torch import Tensor

FACET_OPACITY = 0.5  # only surfels at least this opaque are split: the ones that draw the surface
RIM_SIGMAS = 2.0  # the disc's reach from its centre, in σ


def view_sagitta(kappa_map: Tensor, means: Tensor, scales: Tensor, viewmat: Tensor, K: Tensor) -> Tuple[Tensor, Tensor]:
    """Each surfel's sagitta [N] (px) against the view's prior-normal curvature `kappa_map` [H,W]
    (`curvature.normal_curvature`, rad/px) at its centre's pixel, and its larger scale σ [N] in the view's pixels; both 0 for a
    centre behind the camera or off the image (linear `scales` [N,2]; `viewmat` world-to-camera,
    OpenCV axes; `K` [3,3])."""
    cam = means @ viewmat[:3, :3].T + viewmat[:3, 3]
    z = cam[:, 2]
    pix = cam @ K.T
    h, w = kappa_map.shape
    col = torch.floor(pix[:, 0] / z.clamp_min(1e-9))
    row = torch.floor(pix[:, 1] / z.clamp_min(1e-9))
    inside = (z > 0) & (col >= 0) & (col < w) & (row >= 0) & (row < h)
    index = (row.clamp(0, h - 1) * w + col.clamp(0, w - 1)).long()
    kappa = kappa_map.reshape(-1)[index].to(means) / np.sqrt(2.0)  # the principal curvatures' rms
    sigma = torch.where(inside, scales.max(dim=1).values * K[0, 0].to(means) / z.clamp_min(1e-9), torch.zeros_like(z))
    sagitta = torch.where(inside, RIM_SIGMAS ** 2 / 2.0 * sigma ** 2 * kappa, torch.zeros_like(z))
    return sagitta, sigma


def facet_split_mask(sagitta: Tensor, sigma_px: Tensor, opacities: Tensor, sagitta_px: float, min_sigma_px: float) -> Tensor:
    """Surfels [N] to split: opaque, mean `sagitta` above `sagitta_px`, mean σ (`sigma_px`) at least
    `min_sigma_px`."""
    return (opacities >= FACET_OPACITY) & (sagitta > sagitta_px) & (sigma_px >= min_sigma_px)
