"""Math shared by the surfel and the 3D-Gaussian reference rasterizers.

Each function here has a twin of the same name in the CUDA sources; the two compute the same
function so that one can be read against the other.
"""

from __future__ import annotations

import torch
from torch import Tensor

# Compositing constants of 2DGS (diff-surfel-rasterization `auxiliary.h`, `forward.cu`).
ALPHA_THRESHOLD = 1.0 / 255.0  # a splat with alpha below this is skipped at a pixel
MAX_ALPHA = 0.99  # alpha = min(MAX_ALPHA, opacity * G)
TRANSMITTANCE_THRESHOLD = 1e-4  # compositing stops before the splat that would push T below this
MEDIAN_TRANSMITTANCE = 0.5  # median depth: last splat composited while T > 0.5

SH_C0 = 0.28209479177387814
SH_C1 = 0.4886025119029199
SH_C2 = (1.0925484305920792, -1.0925484305920792, 0.31539156525252005, -1.0925484305920792, 0.5462742152960396)
SH_C3 = (
    -0.5900435899266435,
    2.890611442640554,
    -0.4570457994644658,
    0.3731763325901154,
    -0.4570457994644658,
    1.445305721320277,
    -0.5900435899266435,
)


def quat_to_rotmat(quats: Tensor) -> Tensor:
    """Rotation matrices [N,3,3] from quaternions [N,4] (w, x, y, z; normalised here)."""
    q = quats / quats.norm(dim=-1, keepdim=True)
    w, x, y, z = q.unbind(-1)
    return torch.stack(
        [
            1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
        ],
        dim=-1,
    ).reshape(q.shape[:-1] + (3, 3))


def camera_center(viewmat: Tensor) -> Tensor:
    """World position [3] of the camera of a world-to-camera matrix [4,4]."""
    return -viewmat[:3, :3].T @ viewmat[:3, 3]


def eval_sh(sh_degree: int, coeffs: Tensor, dirs: Tensor) -> Tensor:
    """Colour [N,3] of SH coefficients [N,K,3] (bands up to `sh_degree`) along unit `dirs` [N,3].

    Same basis and sign convention as 3DGS/2DGS (`computeColorFromSH`), without the +0.5 offset.
    """
    result = SH_C0 * coeffs[:, 0]
    if sh_degree < 1:
        return result
    x, y, z = dirs[:, 0:1], dirs[:, 1:2], dirs[:, 2:3]
    result = result - SH_C1 * y * coeffs[:, 1] + SH_C1 * z * coeffs[:, 2] - SH_C1 * x * coeffs[:, 3]
    if sh_degree < 2:
        return result
    xx, yy, zz, xy, yz, xz = x * x, y * y, z * z, x * y, y * z, x * z
    result = (
        result
        + SH_C2[0] * xy * coeffs[:, 4]
        + SH_C2[1] * yz * coeffs[:, 5]
        + SH_C2[2] * (2.0 * zz - xx - yy) * coeffs[:, 6]
        + SH_C2[3] * xz * coeffs[:, 7]
        + SH_C2[4] * (xx - yy) * coeffs[:, 8]
    )
    if sh_degree < 3:
        return result
    return (
        result
        + SH_C3[0] * y * (3.0 * xx - yy) * coeffs[:, 9]
        + SH_C3[1] * xy * z * coeffs[:, 10]
        + SH_C3[2] * y * (4.0 * zz - xx - yy) * coeffs[:, 11]
        + SH_C3[3] * z * (2.0 * zz - 3.0 * xx - 3.0 * yy) * coeffs[:, 12]
        + SH_C3[4] * x * (4.0 * zz - xx - yy) * coeffs[:, 13]
        + SH_C3[5] * z * (xx - yy) * coeffs[:, 14]
        + SH_C3[6] * x * (xx - 3.0 * yy) * coeffs[:, 15]
    )


def splat_colors(colors: Tensor, sh_degree: int | None, means: Tensor, viewmat: Tensor) -> Tensor:
    """Per-splat colour [N,C]: SH evaluated towards the camera (+0.5, clamped at 0, as 2DGS), or
    the precomputed colours unchanged when `sh_degree` is None."""
    if sh_degree is None:
        return colors
    dirs = means - camera_center(viewmat)[None]
    dirs = dirs / dirs.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    return torch.relu(eval_sh(sh_degree, colors, dirs) + 0.5)


def opacity_cutoff_sq(opacities: Tensor) -> Tensor:
    """Largest Gaussian exponent rho (G = exp(-rho/2)) at which `opacity * G` still reaches
    ALPHA_THRESHOLD: 2 ln(255 o). Negative where the splat can never contribute.

    Screen bounds drawn at this radius lose no contribution, so the tiled renderer equals the
    dense definition exactly (2DGS draws them at a fixed 3 sigma, which cuts opaque splats)."""
    return 2.0 * torch.log(opacities.clamp_min(1e-30) / ALPHA_THRESHOLD)


def ndc_depth(z: Tensor, near: float, far: float) -> Tensor:
    """2DGS's distortion depth m = far/(far-near) * (1 - near/z), in [0, 1) for z in [near, far)."""
    return (far / (far - near)) * (1.0 - near / z)



def pixel_range(lo: Tensor, hi: Tensor, size: int) -> tuple[Tensor, Tensor]:
    """Integer pixel indices [first, last] whose centres (i + 0.5) lie in the interval [lo, hi],
    clamped to the image; first > last where the interval misses the image."""
    first = torch.ceil(lo - 0.5).clamp(min=0, max=size).long()
    last = torch.floor(hi - 0.5).clamp(min=-1, max=size - 1).long()
    return first, last

