"""Per-surfel and per-(surfel, pixel) math of the 2DGS rasterizer (paper Eq. 4-11).

A surfel k is the plane patch P(u, v) = p + s_u t_u u + s_v t_v v with G(u, v) = exp(-(u²+v²)/2).
`surfel_transform` builds the 3x3 matrix T = K [s_u t_u, s_v t_v, p]_cam that maps (u, v, 1) to
homogeneous pixels (x w, y w, w), w = camera z (2DGS `compute_transmat`). Pixels are evaluated in
coordinates relative to the projected centre (accuracy in float32), and the ray-plane intersection
of 2DGS (k = x T_w - T_u, l = y T_w - T_v, p = k x l, (u, v) = p_xy / p_z) is written as the linear
form p = A + dx B + dy C with A = T_u' x T_v', B = T_v' x T_w, C = T_w x T_u'.

The low-pass filter (paper Eq. 11) is 2DGS's max(G(u, v), exp(-|d|²)) ("2dgs"), or the same filter
scaled to the surfel's projected footprint ("coverage"): k exp(-|d|²) with k = sqrt(det Σ / det(Σ + sI)),
Σ = J Jᵀ the screen covariance of the surfel at its centre (J = d(pixel)/d(u, v)) and s = 1/2 px² the
filter's variance (Mip-Splatting's 2D filter factor). A surfel seen edge-on then covers (almost) no
pixels instead of a ~1 px blob, so silhouettes are not dilated. "none" switches the filter off (the
offset NO_FILTER_OFFSET puts the filter branch beyond every cutoff): a surfel covers exactly its
ray-splat footprint, so the rendered silhouette is its geometry's (both filters add mass beyond it,
which training pays for by moving the surface inwards; benchmarks/RESULTS.md, surface bias).
"""

from __future__ import annotations

import torch
from torch import Tensor

from .common import opacity_cutoff_sq, quat_to_rotmat

LOWPASS_MODES = ("2dgs", "coverage", "none")
FILTER_VARIANCE = 0.5  # px²: exp(-|d|²) = exp(-|d|² / (2 s)) (2DGS FilterInvSquare = 2)
MIN_FOOTPRINT = 1e-10  # px⁴ floor of det Σ: an exactly edge-on surfel gets k ~ 1e-5, below any alpha
NO_FILTER_OFFSET = 1e4  # "none": 2|d|² + offset exceeds every opacity cutoff (2 ln 255 ~ 11), finite (no inf - inf)


def surfel_transform(means: Tensor, quats: Tensor, scales: Tensor, viewmat: Tensor, K: Tensor) -> tuple[Tensor, Tensor]:
    """T [N,3,3] (rows T_u, T_v, T_w) and the world-frame surfel normal t_w [N,3]."""
    R = quat_to_rotmat(quats)
    rot_cw, t_cw = viewmat[:3, :3], viewmat[:3, 3]
    mean_c = means @ rot_cw.T + t_cw
    tu_c = (R[:, :, 0] @ rot_cw.T) * scales[:, 0:1]
    tv_c = (R[:, :, 1] @ rot_cw.T) * scales[:, 1:2]
    cols = torch.stack([tu_c, tv_c, mean_c], dim=-1)
    return K @ cols, R[:, :, 2]


def facing_normal(normal_world: Tensor, means: Tensor, viewmat: Tensor) -> Tensor:
    """Surfel normal flipped to face the camera (2DGS DUAL_VISIABLE: sign of -dot(p_view, n_view))."""
    cam = -viewmat[:3, :3].T @ viewmat[:3, 3]
    cos = -((means - cam[None]) * normal_world).sum(-1, keepdim=True)
    return normal_world * torch.sign(cos).detach()


def projected_center(T: Tensor) -> tuple[Tensor, Tensor]:
    """Pixel position (x, y) of the surfel centre: (T_u.z, T_v.z) / T_w.z (the paper's filter centre c)."""
    return T[:, 0, 2] / T[:, 2, 2], T[:, 1, 2] / T[:, 2, 2]


def intersection_planes(T: Tensor, xc: Tensor, yc: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """A, B, C [N,3] of the centre-relative linear form p = A + dx B + dy C:
    tu' = T_u - xc T_w, tv' = T_v - yc T_w, A = tu' x tv', B = tv' x T_w, C = T_w x tu'."""
    tw = T[:, 2]
    tu = T[:, 0] - xc[:, None] * tw
    tv = T[:, 1] - yc[:, None] * tw
    return torch.linalg.cross(tu, tv), torch.linalg.cross(tv, tw), torch.linalg.cross(tw, tu)


def screen_planes(T: Tensor, xc: Tensor, yc: Tensor, screen_offset: Tensor) -> Tensor:
    """[N,9] zeros whose gradient is 2DGS's densification gradient: the change of (A, B, C) when the
    centre's homogeneous pixel position (T_u.z, T_v.z) moves by T_w.z * `screen_offset` [N,2] (zeros;
    T, xc, yc get no gradient through it). `surfel_rho_depth` adds it to (A, B, C) only at the pixels
    where 2DGS's filter would take the ray–splat branch, so `screen_offset.grad` is 2DGS's statistic
    (the ray–splat branch's screen gradient) whatever filter renders."""
    T, xc, yc = T.detach(), xc.detach(), yc.detach()
    shift = torch.zeros_like(T)
    shift[:, 0, 2] = T[:, 2, 2] * screen_offset[:, 0]
    shift[:, 1, 2] = T[:, 2, 2] * screen_offset[:, 1]
    moved, still = intersection_planes(T + shift, xc, yc), intersection_planes(T, xc, yc)
    return torch.cat([m - s for m, s in zip(moved, still)], dim=1)


def filter_offset(T: Tensor, xc: Tensor, yc: Tensor, lowpass: str) -> Tensor:
    """[N] exponent offset -2 ln k of the low-pass branch (rho_filter = 2|d|² + offset): 0 for "2dgs",
    ln det(Σ + sI) - ln det Σ for "coverage", NO_FILTER_OFFSET for "none" (see the module docstring)."""
    if lowpass == "2dgs":
        return torch.zeros_like(xc)
    if lowpass == "none":
        return torch.full_like(xc, NO_FILTER_OFFSET)
    w = T[:, 2, 2]
    j00 = (T[:, 0, 0] - xc * T[:, 2, 0]) / w
    j01 = (T[:, 0, 1] - xc * T[:, 2, 1]) / w
    j10 = (T[:, 1, 0] - yc * T[:, 2, 0]) / w
    j11 = (T[:, 1, 1] - yc * T[:, 2, 1]) / w
    det_sigma = (j00 * j11 - j01 * j10) ** 2
    trace = j00 * j00 + j01 * j01 + j10 * j10 + j11 * j11
    s = FILTER_VARIANCE
    return torch.log(det_sigma + s * trace + s * s) - torch.log(det_sigma + MIN_FOOTPRINT)


def surfel_bounds(T: Tensor, opacities: Tensor, offset: Tensor, width: int, height: int) -> tuple[Tensor, Tensor]:
    """Screen box (xmin, xmax, ymin, ymax) [N,4] in pixels and radius [N] (int) of each surfel.

    The box covers the exact projection of the ellipse u²+v² <= c² (dual conic of 2DGS
    `compute_aabb`, in centre-relative coordinates) and the low-pass disk 2|x-c|² + offset <= c², with the
    opacity-aware cutoff c² = 2 ln(255 o): every pixel where alpha can reach 1/255 lies inside.
    Where the ellipse crosses the camera plane (its projection is unbounded) the box is the image.
    Computed in float64 without gradient; widened by a hair so that rounding never cuts a pixel.
    """
    with torch.no_grad():
        T64 = T.detach().double()
        cut2 = opacity_cutoff_sq(opacities.detach().double())
        xc, yc = projected_center(T64)
        tw = T64[:, 2]
        tu = T64[:, 0] - xc[:, None] * tw
        tv = T64[:, 1] - yc[:, None] * tw
        d = cut2 * (tw[:, 0] ** 2 + tw[:, 1] ** 2) - tw[:, 2] ** 2
        bounded = d < 0
        d_safe = torch.where(bounded, d, torch.full_like(d, -1.0))
        f = torch.stack([cut2, cut2, torch.full_like(cut2, -1.0)], dim=-1) / d_safe[:, None]
        bx = (f * tu * tw).sum(-1)
        by = (f * tv * tw).sum(-1)
        hx = (bx**2 - (f * tu * tu).sum(-1)).clamp_min(0).sqrt()
        hy = (by**2 - (f * tv * tv).sum(-1)).clamp_min(0).sqrt()
        rf = ((cut2 - offset.detach().double()).clamp_min(0) / 2).sqrt()
        pad = 1e-3 + 1e-6 * (hx + hy)
        xmin = xc + torch.minimum(bx - hx, -rf) - pad
        xmax = xc + torch.maximum(bx + hx, rf) + pad
        ymin = yc + torch.minimum(by - hy, -rf) - pad
        ymax = yc + torch.maximum(by + hy, rf) + pad
        inf = torch.full_like(xmin, float("inf"))
        box = torch.stack(
            [torch.where(bounded, xmin, -inf), torch.where(bounded, xmax, inf),
             torch.where(bounded, ymin, -inf), torch.where(bounded, ymax, inf)],
            dim=-1,
        )
        radius = torch.where(bounded, torch.ceil(torch.maximum(torch.maximum(hx, hy), rf)),
                             torch.full_like(hx, float(max(width, height))))
        return box, radius.long()


def surfel_rho_depth(params: Tensor, dx: Tensor, dy: Tensor, planes: Tensor | None = None) -> tuple[Tensor, Tensor]:
    """Gaussian exponent rho (G = exp(-rho/2)) and depth z at centre-relative pixel offsets.

    `params` [..., 13] holds A, B, C, T_w and the filter offset per surfel, `dx`, `dy` the pixel
    offsets. rho = min(u²+v², 2|d|² + offset): the ray-splat intersection (paper Eq. 8-10) or the
    low-pass filter (Eq. 11, `filter_offset`). z is the camera depth of the intersection; where the filter wins (sub-pixel or
    edge-on surfels, whose intersection can be arbitrarily far) it is the centre depth T_w.z.
    Branch choices are float masks without gradient (fast backward on CPU, no NaN through the
    unused branch). `planes` [..., 9] (`screen_planes`, zeros) is added to (A, B, C) where 2DGS's
    filter (offset 0) would take the ray–splat branch, u²+v² <= 2|d|².
    """
    a, b, c, tw, offset = params[..., 0:3], params[..., 3:6], params[..., 6:9], params[..., 9:12], params[..., 12]
    rho2d_paper = 2.0 * (dx * dx + dy * dy)
    rho2d = rho2d_paper + offset
    if planes is not None:
        with torch.no_grad():
            px = a[..., 0] + dx * b[..., 0] + dy * c[..., 0]
            py = a[..., 1] + dx * b[..., 1] + dy * c[..., 1]
            pz = a[..., 2] + dx * b[..., 2] + dy * c[..., 2]
            paper = ((px * px + py * py <= rho2d_paper * pz * pz) & (pz != 0)).to(dx.dtype)[..., None]
        a, b, c = a + paper * planes[..., 0:3], b + paper * planes[..., 3:6], c + paper * planes[..., 6:9]
    px = a[..., 0] + dx * b[..., 0] + dy * c[..., 0]
    py = a[..., 1] + dx * b[..., 1] + dy * c[..., 1]
    pz = a[..., 2] + dx * b[..., 2] + dy * c[..., 2]
    with torch.no_grad():
        use3d = ((px * px + py * py <= rho2d * pz * pz) & (pz != 0)).to(dx.dtype)
    pz_safe = pz * use3d + (1.0 - use3d)
    u = px / pz_safe * use3d
    v = py / pz_safe * use3d
    rho = u * u + v * v + (1.0 - use3d) * rho2d
    z = u * tw[..., 0] + v * tw[..., 1] + tw[..., 2]
    return rho, z
