"""2DGS adaptive density control (clone / in-plane split / prune / opacity reset) with Adam state
kept consistent: every change of the surfel set goes through `update_params`, which rewrites each
parameter and the matching rows of its optimizer's moments (zero rows for new surfels).

Constants are 2DGS's (`arguments/__init__.py`, `scene/gaussian_model.py`): gradient threshold 2e-4
on the mean NDC-space gradient norm, clone if max scale ≤ 1% of the scene extent else split into 2
children sampled in the surfel plane (std (s_u, s_v, 0)) with scales / 1.6, prune opacity < 0.05 and,
after the size-prune step, max scale > 10% of the extent. With the model's `densify_weighting`
curvature (not in the paper) each view's gradient norm is weighted by `pixel_weights` of the view's
prior-normal curvature map before it is averaged (`stage1/curvature.py`). After an opacity reset the
opacity prune waits `reset_prune_pause` steps (absolute, not scaled): in 2DGS the next densification
comes 100 steps after a reset, and a short run's scaled interval would prune every surfel before any
recovers. With `facet_sagitta_px` > 0 (not in 2DGS) the opaque surfels too flat for the surface under
them, which `stage1/facet_split.py` picks from these statistics, are split as well. 2DGS's 20-pixel
screen-size test never fires (its max_radii2D is zeroed by the densification just before the test),
so it is not applied.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Dict, Iterable, Optional

import numpy as np
import torch
from torch import Tensor, nn

from rasterizer_cuda.reference.common import quat_to_rotmat


@dataclass(frozen=True)
class DensityConfig:
    """2DGS densification constants."""

    grad_threshold: float = 2e-4  # densify_grad_threshold (NDC units, as 3DGS/2DGS)
    percent_dense: float = 0.01  # clone/split boundary as a fraction of the scene extent
    prune_opacity: float = 0.05  # opacity_cull
    max_world_scale: float = 0.1  # prune surfels larger than this fraction of the extent
    split_children: int = 2  # N of densify_and_split
    split_scale_divisor: float = 1.6  # children scales = s / (0.8 N)
    opacity_reset: bool = True  # 2DGS: min(opacity, reset_opacity) every opacity_reset_interval while densifying
    reset_opacity: float = 0.01  # opacity reset value (min(opacity, 0.01))
    reset_scale_hold: int = 0  # not in 2DGS: steps after each reset with the scales held while the opacities regrow (0 = 2DGS)
    reset_prune_pause: int = 100  # steps after a reset without opacity pruning (2DGS: next densify is 100 later)
    facet_sagitta_px: float = 0.0  # not in 2DGS: also split opaque surfels whose rim departs from the prior normals' curvature by more than this (px; 0 = off; stage1/facet_split.py)
    facet_min_sigma_px: float = 0.5  # not in 2DGS: ... down to this larger scale (px in the views that see them)


def update_params(params: nn.ParameterDict, optimizers: Dict[str, torch.optim.Optimizer],
                  param_fn: Callable[[str, Tensor], Tensor], state_fn: Callable[[str, Tensor], Tensor],
                  names: Optional[Iterable[str]] = None) -> None:
    """Replace each parameter p (of `names`, default all) by param_fn(name, p) and each of its Adam
    moments m by state_fn(name, m); the optimizer then holds the new parameter."""
    for name in list(names if names is not None else params.keys()):
        old = params[name]
        new = nn.Parameter(param_fn(name, old.detach()), requires_grad=old.requires_grad)
        params[name] = new
        optimizer = optimizers.get(name)
        if optimizer is None:
            continue
        for group in optimizer.param_groups:
            group["params"] = [new if p is old else p for p in group["params"]]
        state = optimizer.state.pop(old, None)
        if state:
            for key, value in state.items():
                if key != "step" and torch.is_tensor(value) and value.shape == old.shape:
                    state[key] = state_fn(name, value)
            optimizer.state[new] = state


def keep_surfels(params: nn.ParameterDict, optimizers: Dict[str, torch.optim.Optimizer], keep: Tensor) -> None:
    """Keep only the surfels where `keep` [N] is True (parameters and Adam moments)."""
    update_params(params, optimizers, lambda _, p: p[keep], lambda _, m: m[keep])


def append_surfels(params: nn.ParameterDict, optimizers: Dict[str, torch.optim.Optimizer], new: Dict[str, Tensor]) -> None:
    """Append surfels (`new` has one tensor per parameter); their Adam moments start at zero."""
    update_params(params, optimizers, lambda n, p: torch.cat([p, new[n].to(p)]),
                  lambda n, m: torch.cat([m, torch.zeros_like(new[n]).to(m)]))


def reset_opacity(params: nn.ParameterDict, optimizers: Dict[str, torch.optim.Optimizer], value: float) -> None:
    """opacity ← min(opacity, value) (logit parameter), with its Adam moments zeroed (2DGS)."""
    cap = float(np.log(value / (1 - value)))
    update_params(params, optimizers, lambda _, p: p.clamp_max(cap), lambda _, m: torch.zeros_like(m), names=["opacities"])


def scene_extent(camera_centers: Tensor) -> float:
    """2DGS `cameras_extent`: 1.1 × the largest camera distance from the cameras' centroid."""
    centers = camera_centers.reshape(-1, 3)
    return 1.1 * float((centers - centers.mean(0)).norm(dim=-1).max()) if len(centers) > 1 else 1.0


class DensityStats(nn.Module):
    """Per-surfel densification statistics; buffers, so they are saved with the model."""

    def __init__(self, n: int = 0) -> None:
        super().__init__()
        self.register_buffer("grad_sum", torch.zeros(n))
        self.register_buffer("count", torch.zeros(n))
        self.register_buffer("sagitta_sum", torch.zeros(n))  # facet split: per-view sagitta (px)
        self.register_buffer("sigma_px_sum", torch.zeros(n))  # ... and larger scale (px)

    def reset(self, n: int) -> None:
        for name in ("grad_sum", "count", "sagitta_sum", "sigma_px_sum"):
            setattr(self, name, torch.zeros(n, device=self.count.device))

    def mean(self, name: str) -> Tensor:
        """The mean of a per-view sum over the views that saw each surfel."""
        return getattr(self, name) / self.count.clamp_min(1)

    def accumulate(self, means2d_grad: Tensor, radii: Tensor, width: int, height: int,
                   weights: Optional[Tensor] = None, facet: Optional[tuple[Tensor, Tensor]] = None) -> None:
        """Add the NDC-space gradient norm (pixel gradient × (W/2, H/2)) of the visible surfels, times
        their `weights` [N] if given (`densify_weighting` curvature), and the view's (sagitta, σ in
        px) [N] of `facet_split.view_sagitta` if given."""
        vis = radii > 0
        ndc = means2d_grad * torch.tensor([width / 2.0, height / 2.0], dtype=means2d_grad.dtype, device=means2d_grad.device)
        norm = ndc.norm(dim=-1)
        if weights is not None:
            norm = norm * weights.to(norm)
        self.grad_sum[vis] += norm[vis].to(self.grad_sum)
        self.count[vis] += 1
        if facet is not None:
            self.sagitta_sum[vis] += facet[0][vis].to(self.sagitta_sum)
            self.sigma_px_sum[vis] += facet[1][vis].to(self.sigma_px_sum)


def centre_pixels(means: Tensor, viewmat: Tensor, K: Tensor, height: int, width: int) -> tuple[Tensor, Tensor, Tensor]:
    """The flat pixel index [N] (clamped to the image) of each surfel centre [N,3] in the view
    (world-to-camera `viewmat`, OpenCV axes), whether it lies in front of the camera on the image
    [N], and its depth z [N]."""
    cam = means @ viewmat[:3, :3].T + viewmat[:3, 3]
    z = cam[:, 2]
    pix = cam @ K.T
    col = torch.floor(pix[:, 0] / z.clamp_min(1e-9))
    row = torch.floor(pix[:, 1] / z.clamp_min(1e-9))
    inside = (z > 0) & (col >= 0) & (col < width) & (row >= 0) & (row < height)
    return (row.clamp(0, height - 1) * width + col.clamp(0, width - 1)).long(), inside, z


def pixel_weights(weight_map: Tensor, means: Tensor, viewmat: Tensor, K: Tensor) -> Tensor:
    """`weight_map` [H,W] at the pixel of each surfel centre [N,3] in the view (world-to-camera
    `viewmat`, OpenCV axes); 1 for a centre behind the camera or off the image."""
    index, inside, z = centre_pixels(means, viewmat, K, *weight_map.shape)
    return torch.where(inside, weight_map.reshape(-1)[index], torch.ones_like(z))


def split_children(params: nn.ParameterDict, sel: Tensor, cfg: DensityConfig, generator: torch.Generator) -> Dict[str, Tensor]:
    """2DGS `densify_and_split` children of the surfels in `sel`: positions sampled in their plane."""
    n = cfg.split_children
    scales = torch.exp(params["scales"].detach()[sel]).repeat(n, 1)
    rot = quat_to_rotmat(params["quats"].detach()[sel]).repeat(n, 1, 1)
    noise = torch.randn(scales.shape, generator=generator, dtype=scales.dtype, device="cpu").to(scales.device) * scales
    offset = (rot[:, :, :2] @ noise[:, :, None])[..., 0]
    out = {name: p.detach()[sel].repeat(n, *([1] * (p.dim() - 1))) for name, p in params.items()}
    out["means"] = out["means"] + offset
    out["scales"] = torch.log(scales / (cfg.split_scale_divisor * n / 2.0))
    return out


def densify_and_prune(params: nn.ParameterDict, optimizers: Dict[str, torch.optim.Optimizer], stats: DensityStats,
                      cfg: DensityConfig, extent: float, prune_opacity: bool, size_prune: bool,
                      generator: torch.Generator, facet: Optional[Tensor] = None) -> Dict[str, int]:
    """One 2DGS densification step, also splitting the surfels of `facet` [N] (the facet split's
    candidates, `facet_split.facet_candidates`) that the gradient does not clone or split; returns the
    counts of cloned, split (for the gradient), split for the facet test and pruned surfels."""
    grads = stats.mean("grad_sum")
    big = torch.exp(params["scales"].detach()).max(dim=-1).values > cfg.percent_dense * extent
    hot = grads >= cfg.grad_threshold
    clone, split = hot & ~big, hot & big
    facet = torch.zeros_like(hot) if facet is None else facet & ~hot
    split = split | facet
    n0 = len(grads)
    new = {name: p.detach()[clone] for name, p in params.items()}
    children = split_children(params, split, cfg, generator)
    new = {name: torch.cat([new[name], children[name]]) for name in new}
    append_surfels(params, optimizers, new)
    opacity = torch.sigmoid(params["opacities"].detach()[..., 0])
    prune = (opacity < cfg.prune_opacity) if prune_opacity else torch.zeros_like(opacity, dtype=torch.bool)
    if size_prune:
        prune |= torch.exp(params["scales"].detach()).max(dim=-1).values > cfg.max_world_scale * extent
    prune[:n0] |= split
    keep_surfels(params, optimizers, ~prune)
    stats.reset(len(params["means"]))
    return {"cloned": int(clone.sum()), "split": int(split.sum()) - int(facet.sum()), "facet_split": int(facet.sum()),
            "pruned": int(prune.sum()) - int(split.sum())}
