"""Splitting the surfels that are too flat for the surface under them (not in 2DGS or the paper).

A surfel is a flat disc. On a surface of curvature κ a disc reaching a = 2σ from its centre (σ its
larger scale) departs from the surface at its rim by the sagitta a²κ/2 = 2σ²κ. The trained surface
sits inside the truth where it is convex and outside where it is concave, and flat discs were a
candidate cause; 2DGS splits only a surfel whose view-space gradient is high, which an object stops
giving once it is fitted, so this split follows the surface's shape instead. Measured, it makes the
object's surfels smaller without removing that pattern (benchmarks/RESULTS.md, surface bias: the
signed offset follows the surface's curvature), and no preset uses it.

In each training view, κ at a surfel is the curvature of the view's prior normals at its centre's
pixel, in radians per pixel: the surface's curvature in 1/pixel there. `curvature.normal_curvature`
is the normals' gradient norm, sqrt(k1² + k2²), so κ is that over √2, the principal curvatures' rms
(1/R on a sphere of R pixels, 1/(√2 R) on a cylinder). σ is measured in that view's pixels (σ f / z),
so the sagitta 2σ²κ is in pixels. Both are averaged over the views that see the surfel between two
densifications (`DensityStats`). An opaque surfel whose mean sagitta exceeds `facet_sagitta_px` and
whose mean σ is at least `facet_min_sigma_px` is split as 2DGS splits (two children in its plane
with its opacity, scales / 1.6), which a few densifications repeat until its children are flat
enough or small enough.
"""

from __future__ import annotations

from typing import Optional, Tuple

import numpy as np
import torch
from torch import Tensor, nn

from .density import DensityConfig, DensityStats, centre_pixels

FACET_OPACITY = 0.5  # only surfels at least this opaque are split: the ones that draw the surface
RIM_SIGMAS = 2.0  # the disc's reach from its centre, in σ


def view_sagitta(kappa_map: Tensor, means: Tensor, scales: Tensor, viewmat: Tensor, K: Tensor) -> Tuple[Tensor, Tensor]:
    """Each surfel's sagitta [N] (px) against the view's prior-normal curvature `kappa_map` [H,W]
    (`curvature.normal_curvature`, rad/px) at its centre's pixel, and its larger scale σ [N] in the
    view's pixels; both 0 for a centre behind the camera or off the image (linear `scales` [N,2];
    `viewmat` world-to-camera, OpenCV axes; `K` [3,3])."""
    index, inside, z = centre_pixels(means, viewmat, K, *kappa_map.shape)
    kappa = kappa_map.reshape(-1)[index].to(means) / np.sqrt(2.0)  # the principal curvatures' rms
    sigma = torch.where(inside, scales.max(dim=1).values * K[0, 0].to(means) / z.clamp_min(1e-9), torch.zeros_like(z))
    sagitta = torch.where(inside, RIM_SIGMAS ** 2 / 2.0 * sigma ** 2 * kappa, torch.zeros_like(z))
    return sagitta, sigma


def facet_split_mask(sagitta: Tensor, sigma_px: Tensor, opacities: Tensor, sagitta_px: float, min_sigma_px: float) -> Tensor:
    """Surfels [N] to split: opaque, mean `sagitta` above `sagitta_px`, mean σ (`sigma_px`) at least
    `min_sigma_px`."""
    return (opacities >= FACET_OPACITY) & (sagitta > sagitta_px) & (sigma_px >= min_sigma_px)


def facet_candidates(params: nn.ParameterDict, stats: DensityStats, cfg: DensityConfig) -> Optional[Tensor]:
    """The surfels [N] the facet test splits, from the statistics since the last densification; None
    when `cfg.facet_sagitta_px` is 0 (off)."""
    if not cfg.facet_sagitta_px > 0:
        return None
    return facet_split_mask(stats.mean("sagitta_sum"), stats.mean("sigma_px_sum"),
                            torch.sigmoid(params["opacities"].detach()[..., 0]), cfg.facet_sagitta_px, cfg.facet_min_sigma_px)
