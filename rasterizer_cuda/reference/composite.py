"""Front-to-back alpha compositing of depth-sorted splat lists (2DGS `renderCUDA`).

Lists are dense [tiles, L, pixels] blocks (L = longest list of the chunk, padded with alpha 0).
"""

from __future__ import annotations

import torch
from torch import Tensor

from .common import ALPHA_THRESHOLD, MAX_ALPHA, MEDIAN_TRANSMITTANCE, TRANSMITTANCE_THRESHOLD, ndc_depth

# Exponent used in place of rho where a pair is out of reach, so that exp() never sees huge
# arguments (slow on CPU); the pair's alpha is zeroed anyway.
_RHO_OUT_OF_REACH = 100.0


def splat_alpha(rho: Tensor, z: Tensor, opacity: Tensor, cutoff_sq: Tensor, near: float) -> Tensor:
    """alpha = min(MAX_ALPHA, o exp(-rho/2)), zero where it is below ALPHA_THRESHOLD or the depth
    is in front of the near plane. Masks are float multipliers without gradient."""
    with torch.no_grad():
        reach = ((rho <= cutoff_sq) & (z > near)).to(rho.dtype)
    g = torch.exp(-0.5 * (rho * reach + _RHO_OUT_OF_REACH * (1.0 - reach)))
    a = opacity * g
    with torch.no_grad():
        keep = reach * (a >= ALPHA_THRESHOLD).to(a.dtype)
        unclamped = (a < MAX_ALPHA).to(a.dtype)
    return (a * unclamped + MAX_ALPHA * (1.0 - unclamped)) * keep


def sort_order_weights(alpha: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Front-to-back weights w = alpha T_excl [T,L,P], with T_excl (transmittance before each splat)
    and the (no-grad) mask of the splats composited before T would drop below
    TRANSMITTANCE_THRESHOLD."""
    one_minus = 1.0 - alpha
    t_incl = torch.cumprod(one_minus, dim=1)
    t_excl = t_incl / one_minus
    with torch.no_grad():
        composited = (t_incl >= TRANSMITTANCE_THRESHOLD).to(alpha.dtype)
    return alpha * t_excl * composited, t_excl, composited


def median_and_distortion(alpha: Tensor, z: Tensor, w: Tensor, t_excl: Tensor, composited: Tensor, near: float,
                          far: float) -> tuple[Tensor, Tensor]:
    """Median depth [T,P] and 2DGS distortion [T,P] of sort-order weights (see `composite`)."""
    with torch.no_grad():
        hit = (alpha > 0).to(alpha.dtype) * composited
        before_half = hit * (t_excl > MEDIAN_TRANSMITTANCE).to(alpha.dtype)
        order = torch.arange(1, alpha.shape[1] + 1, dtype=alpha.dtype, device=alpha.device)
        last = (before_half * order[None, :, None]).amax(dim=1)
        median_idx = (last - 1).clamp_min(0).long()
    median = z.gather(1, median_idx[:, None, :]).squeeze(1) * (last > 0).to(z.dtype)

    z_safe = z * hit + near * (1.0 - hit)
    m = ndc_depth(z_safe, near, far)
    with torch.no_grad():  # centre m on the first hit: the distortion is shift-invariant, float32 cancels less
        shift = m.gather(1, hit.argmax(dim=1, keepdim=True))
    m = m - shift
    wm = w * m
    wm2 = wm * m
    a_prev = torch.cumsum(w, 1) - w
    m1_prev = torch.cumsum(wm, 1) - wm
    m2_prev = torch.cumsum(wm2, 1) - wm2
    return median, (wm2 * a_prev + w * m2_prev - 2.0 * wm * m1_prev).sum(1)


def composite(alpha: Tensor, z: Tensor, feats: Tensor, near: float, far: float) -> Tensor:
    """Composite [T,L,P] alphas with depths z [T,L,P] and per-splat features [T,L,F].

    Returns [T,P,F+4]: the weighted features, then accumulated alpha A = sum w, depth sum D = sum
    w z, median depth (z of the last splat composited while T > 0.5; 0 where nothing is) and the
    2DGS distortion sum_i w_i (m_i² A_{i-1} + M2_{i-1} - 2 m_i M1_{i-1}) =
    sum_{i,j<i} w_i w_j (m_i - m_j)², m = ndc_depth(z) (squared differences as the official CUDA),
    with m taken relative to the pixel's first hit (same value, centred moments for float32).
    Compositing stops before the splat that would push T below TRANSMITTANCE_THRESHOLD.
    """
    w, t_excl, composited = sort_order_weights(alpha)
    out_feats = torch.einsum("tlp,tlf->tpf", w, feats)
    median, distortion = median_and_distortion(alpha, z, w, t_excl, composited, near, far)
    return torch.cat([out_feats, torch.stack([w.sum(1), (w * z).sum(1), median, distortion], dim=-1)], dim=-1)


LAYER_ANCHORS = ("nearest", "median")


def layer_masks(alpha: Tensor, z: Tensor, median: Tensor, tolerance: float, anchor: str) -> tuple[Tensor, Tensor]:
    """(No-grad) masks [T,L,P] of the hit splats (alpha > 0) in front of a pixel's layer and in it.

    `anchor` "nearest": the layer is every hit at most (1 + `tolerance`) times the pixel's nearest hit
    depth, nothing is in front of it. "median": the layer is the hits within a relative `tolerance` of
    the pixel's sort-order median depth `median` [T,P] (between (1 - tolerance) and (1 + tolerance)
    times it), so transparent splats in front of the surface do not set where it starts; the hits in
    front of it are composited in front of the layer."""
    with torch.no_grad():
        hit = alpha > 0
        if anchor == "nearest":
            nearest = torch.where(hit, z, torch.full_like(z, float("inf"))).amin(dim=1, keepdim=True)
            return torch.zeros_like(alpha), (hit & (z <= nearest * (1.0 + tolerance))).to(alpha.dtype)
        a = median[:, None, :]
        pre = hit & (z < a * (1.0 - tolerance))
        return pre.to(alpha.dtype), (hit & ~pre & (z <= a * (1.0 + tolerance))).to(alpha.dtype)


def composite_layered(alpha: Tensor, z: Tensor, feats: Tensor, near: float, far: float, tolerance: float,
                      anchor: str = "nearest") -> Tensor:
    """`composite` with EWA surface splatting's fuzzy z-buffer (Zwicker et al. 2001) for the colour.

    The layer's splats (`layer_masks`) have their features averaged with the weights alpha_i, so the
    splats of one surface are blended independently of their sort order, and the layer's opacity is
    A_f = 1 - prod(1 - alpha_i). The splats in front of the layer and those behind it are each
    composited front to back (with `composite`'s stop at TRANSMITTANCE_THRESHOLD), in front of it and
    under it: F = F_pre + T_pre (A_f F_front + (1 - A_f) F_back), with T_pre the transmittance of the
    splats in front; A and the depth sum likewise. The median depth and distortion channels are
    `composite`'s. Same [T,P,F+4] layout as `composite`.
    """
    median, distortion = median_and_distortion(alpha, z, *sort_order_weights(alpha), near, far)
    pre, front = layer_masks(alpha, z, median, tolerance, anchor)
    w_pre, _, pre_composited = sort_order_weights(alpha * pre)
    t_pre = torch.prod(1.0 - alpha * pre * pre_composited, dim=1)
    a_front = alpha * front
    norm = a_front.sum(1).clamp_min(1e-12)
    opacity_front = 1.0 - torch.prod(1.0 - a_front, dim=1)
    feats_front = torch.einsum("tlp,tlf->tpf", a_front, feats) / norm[..., None]
    depth_front = (a_front * z).sum(1) / norm
    w_back = sort_order_weights(alpha * (1.0 - front - pre))[0]
    under = 1.0 - opacity_front
    rest_feats = opacity_front[..., None] * feats_front + under[..., None] * torch.einsum("tlp,tlf->tpf", w_back, feats)
    out_feats = torch.einsum("tlp,tlf->tpf", w_pre, feats) + t_pre[..., None] * rest_feats
    acc = w_pre.sum(1) + t_pre * (opacity_front + under * w_back.sum(1))
    depth_sum = (w_pre * z).sum(1) + t_pre * (opacity_front * depth_front + under * (w_back * z).sum(1))
    return torch.cat([out_feats, torch.stack([acc, depth_sum, median, distortion], dim=-1)], dim=-1)
