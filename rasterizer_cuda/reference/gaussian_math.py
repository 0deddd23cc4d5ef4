"""Per-Gaussian and per-(Gaussian, pixel) math of the 3D-Gaussian (EWA) rasterizer (3DGS, gsplat).

Used by the refinement stage (thin Gaussians bound to mesh triangles). Projection is the standard
local-affine EWA approximation with 3DGS's 0.3 px² screen-space dilation; depth is the camera z of
the centre; the normal is the axis of the smallest scale, flipped to face the camera.
"""

from __future__ import annotations

import torch
from torch import Tensor

from .common import opacity_cutoff_sq, quat_to_rotmat


def gaussian_covariance(quats: Tensor, scales: Tensor) -> Tensor:
    """World covariance R S² Rᵀ [N,3,3] of quaternions [N,4] and scales [N,3]."""
    R = quat_to_rotmat(quats)
    M = R * scales[:, None, :]
    return M @ M.transpose(1, 2)


def flattest_axis(quats: Tensor | None, scales: Tensor | None, covars: Tensor) -> Tensor:
    """Unit axis [N,3] of least extent: the rotation column of the smallest scale, or the
    eigenvector of the smallest eigenvalue of a precomputed covariance."""
    if quats is not None and scales is not None:
        R = quat_to_rotmat(quats)
        idx = scales.detach().argmin(dim=1)
        return R.gather(2, idx[:, None, None].expand(-1, 3, 1)).squeeze(2)
    _, vecs = torch.linalg.eigh(covars)
    return vecs[:, :, 0]


def project_gaussians(
    means: Tensor, covars: Tensor, viewmat: Tensor, K: Tensor, width: int, height: int, eps2d: float
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Pixel centres (x, y) [N], conics (a, b, c) [N,3] of the 2D covariance inverse, 2D
    covariance [N,3] (xx, xy, yy) and camera depth [N]. The view direction in the Jacobian is
    clamped to 1.3 times the field of view (3DGS/gsplat) to keep it finite off screen."""
    rot_cw, t_cw = viewmat[:3, :3], viewmat[:3, 3]
    mean_c = means @ rot_cw.T + t_cw
    cov_c = rot_cw @ covars @ rot_cw.T
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    z = mean_c[:, 2]
    z_safe = torch.where(z > 0, z, torch.ones_like(z))
    tan_x, tan_y = mean_c[:, 0] / z_safe, mean_c[:, 1] / z_safe
    lim_x = 0.3 * 0.5 * width / fx
    lim_y = 0.3 * 0.5 * height / fy
    tx = torch.minimum(torch.maximum(tan_x, -cx / fx - lim_x), (width - cx) / fx + lim_x)
    ty = torch.minimum(torch.maximum(tan_y, -cy / fy - lim_y), (height - cy) / fy + lim_y)
    zeros = torch.zeros_like(z)
    J = torch.stack(
        [fx / z_safe, zeros, -fx * tx / z_safe, zeros, fy / z_safe, -fy * ty / z_safe], dim=-1
    ).reshape(-1, 2, 3)
    cov2 = J @ cov_c @ J.transpose(1, 2)
    sxx = cov2[:, 0, 0] + eps2d
    sxy = cov2[:, 0, 1]
    syy = cov2[:, 1, 1] + eps2d
    det = (sxx * syy - sxy * sxy).clamp_min(1e-30)
    conic = torch.stack([syy / det, -sxy / det, sxx / det], dim=-1)
    x = fx * tan_x + cx
    y = fy * tan_y + cy
    return torch.stack([x, y], dim=-1), conic, torch.stack([sxx, sxy, syy], dim=-1), z


def antialias_compensation(cov2d: Tensor, eps2d: float) -> Tensor:
    """[N] Mip-Splatting's 2D-filter opacity factor sqrt(det Σ / det(Σ + eps2d I)) (gsplat
    rasterize_mode="antialiased"), from the dilated covariance (xx, xy, yy) [N,3]: the dilation then
    keeps each Gaussian's integrated opacity instead of widening thin or sub-pixel ones."""
    sxx, sxy, syy = cov2d.unbind(-1)
    det_blur = (sxx * syy - sxy * sxy).clamp_min(1e-30)
    det_orig = (sxx - eps2d) * (syy - eps2d) - sxy * sxy
    return (det_orig / det_blur).clamp_min(0).sqrt()


def gaussian_bounds(cov2d: Tensor, center: Tensor, opacities: Tensor, width: int, height: int) -> tuple[Tensor, Tensor]:
    """Exact screen box [N,4] (xmin, xmax, ymin, ymax) of the ellipse rho <= 2 ln(255 o) and the
    radius [N] (int) in pixels; float64, no gradient, widened by a hair against rounding."""
    with torch.no_grad():
        cut2 = opacity_cutoff_sq(opacities.detach().double()).clamp_min(0)
        c64 = cov2d.detach().double()
        hx = (cut2 * c64[:, 0]).clamp_min(0).sqrt()
        hy = (cut2 * c64[:, 2]).clamp_min(0).sqrt()
        pad = 1e-3 + 1e-6 * (hx + hy)
        xy = center.detach().double()
        box = torch.stack([xy[:, 0] - hx - pad, xy[:, 0] + hx + pad, xy[:, 1] - hy - pad, xy[:, 1] + hy + pad], dim=-1)
        return box, torch.ceil(torch.maximum(hx, hy)).long()


def gaussian_rho_depth(params: Tensor, dx: Tensor, dy: Tensor) -> tuple[Tensor, Tensor]:
    """rho = dᵀ Σ⁻¹ d at centre-relative offsets; `params` [..., 4] = conic (a, b, c), depth."""
    a, b, c, z = params[..., 0], params[..., 1], params[..., 2], params[..., 3]
    rho = a * dx * dx + 2.0 * b * dx * dy + c * dy * dy
    return rho, z.expand_as(rho)
