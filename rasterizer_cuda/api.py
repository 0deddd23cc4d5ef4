"""Public API: `rasterize_surfels` (2DGS), `rasterize_gaussians` (3DGS/EWA), `normal_from_depth`.

Conventions: `viewmat` is world-to-camera in OpenCV axes (x right, y down, z forward); `K` is the
pixel intrinsic matrix; pixel (row i, col j) has its centre at (j + 0.5, i + 0.5) (nerfstudio and
OpenCV; 2DGS's integer centres with cx = (W-1)/2 are the same thing). Outputs are [H, W, C].
"""

from __future__ import annotations

import functools
import os
from dataclasses import dataclass
from typing import Callable, Optional

import torch
from torch import Tensor

from .reference import rasterize as reference
from .reference.composite import LAYER_ANCHORS
from .reference.rasterize import TileFn
from .reference.surfel_math import LOWPASS_MODES

BACKENDS = ("auto", "torch", "cuda", "host")
_warned_auto = False
_cuda_failed: Optional[str] = None  # set when a CUDA kernel could not launch on this card (backend="auto")


@dataclass
class SurfelRender:
    """Outputs of `rasterize_surfels`."""

    rgb: Tensor  # [H,W,C] composited colour plus (1 - alpha) * background
    alpha: Tensor  # [H,W,1] accumulated opacity 1 - T_final
    normal: Tensor  # [H,W,3] world frame, camera-facing surfel normals, alpha-weighted, not normalised
    depth_expected: Tensor  # [H,W,1] sum(w z) / alpha (0 where alpha = 0), z = ray-splat intersection depth
    depth_median: Tensor  # [H,W,1] depth where transmittance crosses 0.5 (0 where nothing is hit)
    distortion: Tensor  # [H,W,1] 2DGS distortion sum_{i,j<i} w_i w_j (m_i - m_j)², m = NDC-like depth
    radii: Tensor  # [N] int screen radius in pixels, 0 for surfels not rendered
    means2d: Tensor  # [N,2] zeros; after backward, .grad = dL/d(screen position) of the ray-splat branch


@dataclass
class GaussianRender:
    """Outputs of `rasterize_gaussians`."""

    rgb: Tensor  # [H,W,C]
    alpha: Tensor  # [H,W,1]
    normal: Tensor  # [H,W,3] world frame, flattest axis facing the camera, alpha-weighted
    depth_expected: Tensor  # [H,W,1] sum(w z) / alpha with z the centre depth (3DGS)
    depth_median: Tensor  # [H,W,1]
    radii: Tensor  # [N]


def _on_host(host: TileFn, device: torch.device) -> TileFn:
    """`host` (a CPU tile rasterizer) for tensors on `device`: inputs copied to the CPU, outputs back
    (autograd follows the copies)."""

    def tiles(*args, **kwargs):
        moved = [a.cpu() if isinstance(a, Tensor) else a for a in args]
        moved_kwargs = {k: v.cpu() if isinstance(v, Tensor) else v for k, v in kwargs.items()}
        return tuple(o.to(device) for o in host(*moved, **moved_kwargs))

    return tiles


def _host_fallback(device: torch.device) -> TileFn:
    from . import compiled
    from .build import BuildError

    try:
        return _on_host(compiled.tile_rasterizer("host"), device)
    except BuildError:
        return reference.rasterize_tiles


def _cuda_with_fallback(cuda: TileFn) -> TileFn:
    """backend="auto" on a GPU: the CUDA kernels until one fails to launch on this card (no kernel
    image for its architecture, ...); then, with one warning naming the card and the fix, the host
    build (the reference if that does not build either) for the rest of the process."""
    from . import compiled

    def tiles(center: Tensor, *args, **kwargs):
        global _cuda_failed
        if _cuda_failed is None:
            try:
                return cuda(center, *args, **kwargs)
            except compiled.KernelLaunchError as exc:
                import warnings

                warnings.warn(f"{exc}; backend='auto' continues with the host build (slow)")
                _cuda_failed = str(exc)
        return _host_fallback(center.device)(center, *args, **kwargs)

    return tiles


def _choose_backend(backend: str, means: Tensor, channels: int) -> tuple[str, TileFn]:
    """(choice, tile rasterizer) for `backend`: "torch" (reference), "cuda" (kernels; float32 tensors
    on a GPU), "host" (the kernels' math compiled for the CPU), "auto" = "cuda" for float32 GPU
    tensors, "host" for CPU tensors, each compiled on first use, else (or if that build fails, with
    one warning) "torch"; a CUDA kernel that cannot launch on the card makes "auto" continue on the
    host build (`_cuda_with_fallback`; the choice is then "torch": reference preprocessing), while an
    explicit "cuda" raises `KernelLaunchError`. The compiled backends take at most 13 colour channels."""
    global _warned_auto
    if backend not in BACKENDS:
        raise ValueError(f"backend: expected one of {BACKENDS}, got {backend!r}")
    from . import compiled
    from .build import BuildError

    fits = channels + 3 <= compiled.MAX_FEATURES
    if backend == "auto":
        if means.is_cuda and means.dtype == torch.float32 and fits:
            choice = "cuda"
        elif means.device.type == "cpu" and fits:
            choice = "host"
        else:
            return "torch", reference.rasterize_tiles
        if choice == "cuda" and _cuda_failed is not None:
            return "torch", _host_fallback(means.device)
        try:
            tiles = compiled.tile_rasterizer(choice)
        except BuildError as exc:
            if not _warned_auto:
                import warnings

                warnings.warn(f"{exc}; using the PyTorch reference backend")
                _warned_auto = True
            return "torch", reference.rasterize_tiles
        return choice, (_cuda_with_fallback(tiles) if choice == "cuda" else tiles)
    if backend == "torch":
        return "torch", reference.rasterize_tiles
    if backend == "cuda":
        if not means.is_cuda or means.dtype != torch.float32:
            raise ValueError(f"backend='cuda': expected float32 tensors on a CUDA device, got {means.dtype} on {means.device}")
    elif means.device.type != "cpu":
        raise ValueError(f"backend='host': expected CPU tensors, got {means.device}")
    if not fits:
        raise ValueError(f"colors: backend={backend!r} takes at most {compiled.MAX_FEATURES - 3} colour channels, got {channels}")
    return backend, compiled.tile_rasterizer(backend)


def _render(backend: str, means: Tensor, channels: int, layer_tolerance: float, layer_anchor: str, fusable: bool,
            unfused: Callable[[TileFn], dict], fused: Callable[[str, TileFn], dict]) -> dict:
    """Render with `_choose_backend`'s tiles (`layer_tolerance` > 0: layered compositing, its layers
    set by `layer_anchor`): the compiled backends preprocess in one fused call, `fused(choice, tiles)`,
    where `fusable` (the camera needs no gradient, no precomputed covariance); otherwise the
    reference's PyTorch preprocessing, `unfused(tiles)`. backend="auto": a CUDA kernel that cannot launch on this card
    (one warning) makes this and every later call use the reference preprocessing and the host build."""
    global _cuda_failed
    if not layer_tolerance >= 0:
        raise ValueError(f"layer_tolerance: expected >= 0, got {layer_tolerance}")
    if layer_anchor not in LAYER_ANCHORS:
        raise ValueError(f"layer_anchor: expected one of {LAYER_ANCHORS}, got {layer_anchor!r}")
    choice, tiles = _choose_backend(backend, means, channels)
    layers = {"layer_tolerance": layer_tolerance, "layer_anchor": layer_anchor} if layer_tolerance > 0 else {}
    tiles = functools.partial(tiles, **layers)
    if choice == "torch" or not fusable:
        return unfused(tiles)
    if backend != "auto" or choice != "cuda":
        return fused(choice, tiles)
    from . import compiled

    try:
        return fused(choice, tiles)
    except compiled.KernelLaunchError as exc:
        import warnings

        warnings.warn(f"{exc}; backend='auto' continues with the host build (slow)")
        _cuda_failed = str(exc)
        host = _host_fallback(means.device)
        return unfused(functools.partial(host, **layers))


def value_checks(check_inputs: Optional[bool]) -> bool:
    """Whether the argument values are checked: `check_inputs`, or when None the SUGAR2D_DEBUG=1
    environment variable. Value checks (finite, ranges) read the tensors back to the host, one
    device synchronisation each on a GPU; shape, dtype and device checks are free and always run."""
    return bool(check_inputs) if check_inputs is not None else os.environ.get("SUGAR2D_DEBUG") == "1"


def _check_tensor(name: str, t: Tensor, shape: tuple, dtype: torch.dtype, device: torch.device,
                  values: bool = False) -> None:
    """Raise ValueError naming `name` unless `t` has `shape` (None = any size), dtype, device and,
    with `values`, finite values."""
    if not isinstance(t, Tensor):
        raise ValueError(f"{name}: expected a torch.Tensor, got {type(t).__name__}")
    if t.dim() != len(shape) or any(s is not None and s != d for s, d in zip(shape, t.shape)):
        want = "[" + ",".join("*" if s is None else str(s) for s in shape) + "]"
        raise ValueError(f"{name}: expected shape {want}, got {list(t.shape)}")
    if t.dtype != dtype:
        raise ValueError(f"{name}: expected dtype {dtype} (same as means), got {t.dtype}")
    if t.device != device:
        raise ValueError(f"{name}: expected device {device} (same as means), got {t.device}")
    if values and not torch.isfinite(t).all():
        raise ValueError(f"{name}: contains NaN or Inf")


def _check_camera(viewmat: Tensor, K: Tensor, width: int, height: int, near: float, far: float,
                  dtype: torch.dtype, device: torch.device, values: bool) -> None:
    _check_tensor("viewmat", viewmat, (4, 4), dtype, device, values)
    _check_tensor("K", K, (3, 3), dtype, device, values)
    if values and (K[0, 0] <= 0 or K[1, 1] <= 0):
        raise ValueError(f"K: focal lengths must be positive, got fx={float(K[0, 0])}, fy={float(K[1, 1])}")
    for name, v in (("width", width), ("height", height)):
        if not isinstance(v, int) or isinstance(v, bool) or v <= 0:
            raise ValueError(f"{name}: expected a positive int (image size), got {v!r}")
    if not (0 < near < far):
        raise ValueError(f"near/far: expected 0 < near < far, got near={near}, far={far}")


def _check_splats(means: Tensor, opacities: Tensor, colors: Tensor, sh_degree: Optional[int], values: bool) -> int:
    """Check the common splat arguments; return the number of colour channels."""
    if not isinstance(means, Tensor) or means.dim() != 2 or means.shape[1] != 3:
        raise ValueError(f"means: expected shape [N,3], got {list(means.shape) if isinstance(means, Tensor) else type(means).__name__}")
    if means.dtype not in (torch.float32, torch.float64):
        raise ValueError(f"means: expected dtype float32 or float64, got {means.dtype}")
    n, dtype, device = means.shape[0], means.dtype, means.device
    _check_tensor("means", means, (n, 3), dtype, device, values)
    _check_tensor("opacities", opacities, (n,), dtype, device, values)
    if values and ((opacities < 0).any() or (opacities > 1).any()):
        raise ValueError("opacities: expected values in [0, 1] (after the sigmoid)")
    if sh_degree is None:
        _check_tensor("colors", colors, (n, None), dtype, device, values)
        return colors.shape[1]
    if not isinstance(sh_degree, int) or not 0 <= sh_degree <= 3:
        raise ValueError(f"sh_degree: expected None or an int in 0..3, got {sh_degree!r}")
    _check_tensor("colors", colors, (n, None, 3), dtype, device, values)
    if colors.shape[1] < (sh_degree + 1) ** 2:
        raise ValueError(f"colors: sh_degree={sh_degree} needs at least {(sh_degree + 1) ** 2} SH coefficients, got {colors.shape[1]}")
    return 3


def _check_rotation_scale(quats: Tensor, scales: Tensor, n_scales: int, n: int, dtype: torch.dtype, device: torch.device,
                          values: bool) -> None:
    _check_tensor("quats", quats, (n, 4), dtype, device, values)
    if values and (quats.norm(dim=1) == 0).any():
        raise ValueError("quats: contains a zero quaternion")
    _check_tensor("scales", scales, (n, n_scales), dtype, device, values)
    if values and (scales <= 0).any():
        raise ValueError("scales: expected positive values (after the exp)")


def _background(background: Optional[Tensor], channels: int, dtype: torch.dtype, device: torch.device,
                values: bool) -> Tensor:
    if background is None:
        return torch.zeros(channels, dtype=dtype, device=device)
    _check_tensor("background", background, (channels,), dtype, device, values)
    return background


def rasterize_surfels(
    means: Tensor,
    quats: Tensor,
    scales: Tensor,
    opacities: Tensor,
    colors: Tensor,
    viewmat: Tensor,
    K: Tensor,
    width: int,
    height: int,
    sh_degree: Optional[int] = None,
    background: Optional[Tensor] = None,
    near: float = 0.01,
    far: float = 100.0,
    backend: str = "auto",
    lowpass: str = "2dgs",
    layer_tolerance: float = 0.0,
    layer_anchor: str = "nearest",
    check_inputs: Optional[bool] = None,
) -> SurfelRender:
    """Render 2D Gaussian surfels (2DGS) from one camera.

    means [N,3], quats [N,4] (w,x,y,z, any norm), scales [N,2] (s_u, s_v, positive), opacities [N]
    in [0,1], colors [N,K,3] SH coefficients with `sh_degree`, or [N,C] precomputed (sh_degree=None).
    `near` culls surfel centres and ray-splat intersections in front of it (2DGS uses 0.2 in its own
    scene units); `near`/`far` also normalise the distortion depth m = far/(far-near)(1 - near/z).
    `lowpass`: "2dgs" = 2DGS's screen filter max(G, exp(-|d|²)) (every surfel covers at least a ~1 px
    blob, edge-on ones too), "coverage" = that filter scaled by the surfel's projected footprint
    (Mip-Splatting's factor), so edge-on surfels do not dilate silhouettes, "none" = no filter (a
    surfel covers exactly its ray-splat footprint; sub-pixel surfels can fall between pixel centres).
    `layer_tolerance` > 0: the colour and alpha are composited with EWA surface splatting's fuzzy
    z-buffer (`reference.composite.composite_layered`): the surfels of a pixel's layer are
    averaged, not blended in sort order (every backend; 0 = 2DGS's front-to-back compositing).
    `layer_anchor` "nearest": the layer is the surfels within a relative depth of `layer_tolerance`
    behind the pixel's nearest one; "median": those within it of the pixel's median depth, in front
    and behind, with the surfels in front of that composited in front of the layer (a transparent
    surfel in front of the surface does not set where its layer starts).
    `check_inputs`: also check the values (finite, opacities in [0,1], positive scales and focal
    lengths, non-zero quaternions); None = only when SUGAR2D_DEBUG=1 (each check syncs a GPU).
    """
    if lowpass not in LOWPASS_MODES:
        raise ValueError(f"lowpass: expected one of {LOWPASS_MODES}, got {lowpass!r}")
    values = value_checks(check_inputs)
    channels = _check_splats(means, opacities, colors, sh_degree, values)
    n, dtype, device = means.shape[0], means.dtype, means.device
    _check_rotation_scale(quats, scales, 2, n, dtype, device, values)
    _check_camera(viewmat, K, width, height, near, far, dtype, device, values)
    bg = _background(background, channels, dtype, device, values)
    from . import compiled

    out = _render(
        backend, means, channels, layer_tolerance, layer_anchor, not (viewmat.requires_grad or K.requires_grad),
        lambda tiles: reference.render_surfels(means, quats, scales, opacities, colors, sh_degree, viewmat, K, width,
                                               height, bg, near, far, tiles, lowpass),
        lambda choice, tiles: compiled.render_surfels(choice, means, quats, scales, opacities, colors, sh_degree,
                                                      viewmat, K, width, height, bg, near, far, tiles, lowpass))
    return SurfelRender(**out)


def rasterize_gaussians(
    means: Tensor,
    quats: Optional[Tensor],
    scales: Optional[Tensor],
    opacities: Tensor,
    colors: Tensor,
    viewmat: Tensor,
    K: Tensor,
    width: int,
    height: int,
    covars: Optional[Tensor] = None,
    sh_degree: Optional[int] = None,
    background: Optional[Tensor] = None,
    near: float = 0.01,
    far: float = 100.0,
    eps2d: float = 0.3,
    backend: str = "auto",
    antialiased: bool = False,
    layer_tolerance: float = 0.0,
    layer_anchor: str = "nearest",
    check_inputs: Optional[bool] = None,
) -> GaussianRender:
    """Render 3D Gaussians (EWA splatting as 3DGS) from one camera.

    Either quats [N,4] + scales [N,3], or a precomputed world covariance `covars` [N,3,3] (then
    quats and scales are None). `eps2d` is the screen-space dilation in px² (3DGS: 0.3);
    `antialiased` scales each opacity by sqrt(det Σ / det(Σ + eps2d I)) (Mip-Splatting, gsplat's
    "antialiased" mode), so the dilation does not widen thin or sub-pixel Gaussians.
    `layer_tolerance`, `layer_anchor`, `check_inputs`: as `rasterize_surfels` (the depth is the
    Gaussian's centre depth).
    """
    values = value_checks(check_inputs)
    channels = _check_splats(means, opacities, colors, sh_degree, values)
    n, dtype, device = means.shape[0], means.dtype, means.device
    if covars is None:
        if quats is None or scales is None:
            raise ValueError("quats/scales: required unless covars is given")
        _check_rotation_scale(quats, scales, 3, n, dtype, device, values)
    else:
        if quats is not None or scales is not None:
            raise ValueError("covars: give either covars or quats+scales, not both")
        _check_tensor("covars", covars, (n, 3, 3), dtype, device, values)
    if eps2d < 0:
        raise ValueError(f"eps2d: expected >= 0, got {eps2d}")
    _check_camera(viewmat, K, width, height, near, far, dtype, device, values)
    bg = _background(background, channels, dtype, device, values)
    from . import compiled

    out = _render(
        backend, means, channels, layer_tolerance, layer_anchor,
        covars is None and not (viewmat.requires_grad or K.requires_grad),
        lambda tiles: reference.render_gaussians(means, quats, scales, covars, opacities, colors, sh_degree, viewmat,
                                                 K, width, height, bg, near, far, eps2d, tiles, antialiased),
        lambda choice, tiles: compiled.render_gaussians(choice, means, quats, scales, opacities, colors, sh_degree,
                                                        viewmat, K, width, height, bg, near, far, eps2d, tiles,
                                                        antialiased))
    out.pop("distortion")
    return GaussianRender(**out)


def normal_from_depth(depth: Tensor, viewmat: Tensor, K: Tensor) -> Tensor:
    """World-frame normals [H,W,3] of a z-depth map [H,W,1] (2DGS `depth_to_normal`).

    Pixel centres are back-projected, n = normalize(dP/drow x dP/dcol) by central differences
    (camera-facing for a visible surface), zero on the 1-pixel border.
    """
    if not isinstance(depth, Tensor) or depth.dim() != 3 or depth.shape[2] != 1:
        raise ValueError(f"depth: expected shape [H,W,1], got {list(depth.shape) if isinstance(depth, Tensor) else type(depth).__name__}")
    h, w = depth.shape[:2]
    if h == 0 or w == 0:
        raise ValueError("depth: zero-size image")
    _check_tensor("viewmat", viewmat, (4, 4), depth.dtype, depth.device)
    _check_tensor("K", K, (3, 3), depth.dtype, depth.device)
    ys, xs = torch.meshgrid(torch.arange(h, dtype=depth.dtype, device=depth.device) + 0.5,
                            torch.arange(w, dtype=depth.dtype, device=depth.device) + 0.5, indexing="ij")
    rays = torch.stack([(xs - K[0, 2]) / K[0, 0], (ys - K[1, 2]) / K[1, 1], torch.ones_like(xs)], dim=-1)
    rot_cw, t_cw = viewmat[:3, :3], viewmat[:3, 3]
    points = (rays * depth - t_cw) @ rot_cw
    d_row = points[2:, 1:-1] - points[:-2, 1:-1]
    d_col = points[1:-1, 2:] - points[1:-1, :-2]
    n = torch.linalg.cross(d_row, d_col, dim=-1)
    n = n / n.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    return torch.nn.functional.pad(n.permute(2, 0, 1), (1, 1, 1, 1)).permute(1, 2, 0)
