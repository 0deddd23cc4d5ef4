"""A learned sky: the colour behind the surfels as a smooth function of the world ray direction.

A photo without a mask shows the sky or a far background behind the object. With 2DGS's fixed
background colour every such pixel must be covered by surfels; nothing constrains their depth there
(the monocular prior is meaningless on the sky and the far limit drops it), so they settle as a
fringe of fragments near the scene and at the horizon, and the TSDF fuses them. `SkyBackground`
gives those pixels a colour of their own: spherical harmonics (3DGS's basis and +0.5 offset) of the
world ray direction, composited where the surfels leave transmittance,
rgb = Σ wᵢ cᵢ + (1 − A) · sky(direction). Low-degree harmonics hold a sky gradient and a soft sun
glow, not an object's texture, so the object and the ground keep being explained by surfels.

A sky behind the surfels also lets them leave things out: a floater or a half-transparent object
surface shows the sky through it at no photometric cost. `sky_alpha_loss` says where the sky is,
from the prior: the depth alignment (`priors/generate.py`) leaves 0 where the aligned prior depth
lies beyond the view's far limit (sky, far background), so those pixels should have alpha 0, and
pixels with a prior depth alpha 1 — a binary cross-entropy on the rendered alpha, as the sky
opacity loss of driving-scene Gaussians (Street Gaussians, DriveStudio) with a segmented sky.
Pixels within `margin_px` of the sky's edge are left out: the prior's edges are blurred, so the
label there is not known to the pixel.
"""

from __future__ import annotations

from typing import Tuple

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from rasterizer_cuda.reference.common import SH_C0, eval_sh


def ray_directions(rot_c2w: Tensor, K: Tensor, width: int, height: int) -> Tensor:
    """Unit world-frame directions [H,W,3] through the pixel centres of an OpenCV camera (rotation
    camera-to-world [3,3], intrinsics K [3,3])."""
    ys, xs = torch.meshgrid(torch.arange(height, dtype=K.dtype, device=K.device) + 0.5,
                            torch.arange(width, dtype=K.dtype, device=K.device) + 0.5, indexing="ij")
    cam = torch.stack([(xs - K[0, 2]) / K[0, 0], (ys - K[1, 2]) / K[1, 1], torch.ones_like(xs)], dim=-1)
    world = cam @ rot_c2w.T
    return world / world.norm(dim=-1, keepdim=True)


class SkyBackground(nn.Module):
    """Sky colour [H,W,3] = max(SH(direction) + 0.5, 0), SH up to `sh_degree` (3 at most)."""

    def __init__(self, sh_degree: int = 3, color: tuple = (0.5, 0.5, 0.5)) -> None:
        super().__init__()
        if not 0 <= sh_degree <= 3:
            raise ValueError(f"sky_sh_degree: expected 0..3, got {sh_degree}")
        self.sh_degree = sh_degree
        coeffs = torch.zeros((sh_degree + 1) ** 2, 3)
        coeffs[0] = (torch.as_tensor(color, dtype=torch.float32) - 0.5) / SH_C0
        self.coeffs = nn.Parameter(coeffs)

    def forward(self, directions: Tensor) -> Tensor:
        flat = directions.reshape(-1, 3)
        rgb = eval_sh(self.sh_degree, self.coeffs[None].expand(len(flat), -1, -1), flat) + 0.5
        return rgb.clamp_min(0).reshape(directions.shape)


def sky_labels(prior_depth: Tensor, margin_px: int) -> Tuple[Tensor, Tensor]:
    """(target [H,W], weight [H,W]) of `sky_alpha_loss` from a view's aligned prior depth [H,W,1]
    (0 = none): target 1 where the prior has a depth, 0 where not; weight 0 within `margin_px`
    of the boundary between the two, and everywhere in a view without any prior depth (its fit
    failed: no sky is known there)."""
    has = (prior_depth[..., 0] > 0).float()
    if not bool(has.any()):
        return has, torch.zeros_like(has)
    if margin_px > 0:
        k = 2 * margin_px + 1
        grow = lambda m: F.max_pool2d(m[None, None], k, stride=1, padding=margin_px)[0, 0]  # noqa: E731
        weight = 1.0 - grow(has) * grow(1.0 - has)
    else:
        weight = torch.ones_like(has)
    return has, weight


def sky_alpha_loss(alpha: Tensor, target: Tensor, weight: Tensor, eps: float = 1e-4) -> Tensor:
    """Weighted mean binary cross-entropy of the rendered alpha [H,W,1] against `target` [H,W]."""
    bce = F.binary_cross_entropy(alpha[..., 0].clamp(eps, 1 - eps), target, weight=weight, reduction="sum")
    return bce / weight.sum().clamp_min(1.0)
