"""The PyTorch reference backend: preprocess splats, bin them into tiles, composite each chunk.

Differentiable with autograd (float32 and float64). Arguments are checked by `rasterizer_cuda.api`.
"""

from __future__ import annotations

from typing import Callable

import torch
from torch import Tensor

from .binning import bin_splats, tile_chunks
from .common import ALPHA_THRESHOLD, opacity_cutoff_sq, splat_colors
from .composite import composite, composite_layered, splat_alpha
from .gaussian_math import antialias_compensation, flattest_axis, gaussian_bounds, gaussian_covariance, gaussian_rho_depth, project_gaussians
from .surfel_math import (facing_normal, filter_offset, intersection_planes, projected_center, screen_planes, surfel_bounds,
                          surfel_rho_depth, surfel_transform)

TILE_SIZE = 4  # 4x4 tiles: fewest wasted splat-pixel pairs on a CPU (16x16 is the CUDA block)
PAIR_BUDGET = 1 << 18  # splat-pixel pairs evaluated per chunk

PairFn = Callable[[Tensor, Tensor, Tensor], tuple[Tensor, Tensor]]
PAIR_FNS: dict[str, PairFn] = {"surfel": surfel_rho_depth, "gaussian": gaussian_rho_depth}
# (center, opacities, pair_params, feats, box, visible, depth, kind, width, height, near, far) -> (image, on_screen)
TileFn = Callable[..., tuple[Tensor, Tensor]]


def rasterize_tiles(
    center: Tensor,
    opacities: Tensor,
    pair_params: Tensor,
    feats: Tensor,
    box: Tensor,
    visible: Tensor,
    depth: Tensor,
    kind: str,
    width: int,
    height: int,
    near: float,
    far: float,
    layer_tolerance: float = 0.0,
    layer_anchor: str = "nearest",
    screen_planes: Tensor | None = None,
) -> tuple[Tensor, Tensor]:
    """Composite all splats into an [H,W,F+4] buffer (features, A, D, median, distortion, see
    `composite`) and return it with the per-splat on-screen mask. `kind` ("surfel" | "gaussian")
    picks the (splat, pixel) function; `layer_tolerance` > 0 composites with `composite_layered`
    (its layers set by `layer_anchor`);
    `screen_planes` [N,9] (surfels, `surfel_math.screen_planes`) carries the densification gradient.
    The compiled backends implement the same signature."""
    pair_fn = PAIR_FNS[kind]
    n, f = feats.shape
    dtype, device = feats.dtype, feats.device
    cut2 = opacity_cutoff_sq(opacities)
    columns = [center, opacities[:, None], cut2[:, None], pair_params, feats]
    packed = torch.cat(columns + ([screen_planes] if screen_planes is not None else []), dim=1)
    pad = torch.zeros(1, packed.shape[1], dtype=dtype, device=device)
    pad[0, 3] = -1.0  # cutoff below any rho: the padding slot never contributes
    packed = torch.cat([packed, pad], dim=0)
    q = pair_params.shape[1]

    bins = bin_splats(box, visible, depth, width, height, TILE_SIZE)
    ts = TILE_SIZE
    local = torch.arange(ts * ts, device=device)
    local_x = (local % ts).to(dtype) + 0.5
    local_y = (local // ts).to(dtype) + 0.5
    n_tiles = bins.tiles_x * bins.tiles_y
    done_tiles, results = [], []
    for tiles, lists in tile_chunks(bins, n, PAIR_BUDGET):
        g = packed[lists]
        pix_x = ((tiles % bins.tiles_x) * ts).to(dtype)[:, None] + local_x[None]
        pix_y = ((tiles // bins.tiles_x) * ts).to(dtype)[:, None] + local_y[None]
        dx = pix_x[:, None, :] - g[:, :, 0:1]
        dy = pix_y[:, None, :] - g[:, :, 1:2]
        if screen_planes is None:
            rho, z = pair_fn(g[:, :, None, 4 : 4 + q], dx, dy)
        else:
            rho, z = pair_fn(g[:, :, None, 4 : 4 + q], dx, dy, g[:, :, None, 4 + q + f :])
        alpha = splat_alpha(rho, z, g[:, :, 2:3], g[:, :, 3:4], near)
        feat = g[:, :, 4 + q : 4 + q + f]
        if layer_tolerance > 0:
            results.append(composite_layered(alpha, z, feat, near, far, layer_tolerance, layer_anchor))
        else:
            results.append(composite(alpha, z, feat, near, far))
        done_tiles.append(tiles)
    out = torch.zeros(n_tiles, ts * ts, f + 4, dtype=dtype, device=device)
    if results:
        out = out.index_copy(0, torch.cat(done_tiles), torch.cat(results))
    image = out.view(bins.tiles_y, bins.tiles_x, ts, ts, f + 4).permute(0, 2, 1, 3, 4)
    image = image.reshape(bins.tiles_y * ts, bins.tiles_x * ts, f + 4)[:height, :width]
    return image, bins.on_screen


def _finish(image: Tensor, n_color: int, background: Tensor) -> dict[str, Tensor]:
    """Split the composited buffer into named outputs (2DGS `render` post-processing)."""
    color = image[..., :n_color]
    normal = image[..., n_color : n_color + 3]
    acc = image[..., n_color + 3 : n_color + 4]
    depth_sum = image[..., n_color + 4 : n_color + 5]
    with torch.no_grad():
        covered = (acc > 0).to(acc.dtype)
    return {
        "rgb": color + (1.0 - acc) * background,
        "alpha": acc,
        "normal": normal,
        "depth_expected": depth_sum / (acc * covered + (1.0 - covered)),
        "depth_median": image[..., n_color + 5 : n_color + 6],
        "distortion": image[..., n_color + 6 : n_color + 7],
    }


def _in_depth_range(z: Tensor, opacities: Tensor, near: float, far: float) -> Tensor:
    return (z > near) & (z < far) & (opacities > ALPHA_THRESHOLD)


def render_surfels(
    means: Tensor,
    quats: Tensor,
    scales: Tensor,
    opacities: Tensor,
    colors: Tensor,
    sh_degree: int | None,
    viewmat: Tensor,
    K: Tensor,
    width: int,
    height: int,
    background: Tensor,
    near: float,
    far: float,
    tiles: TileFn = rasterize_tiles,
    lowpass: str = "2dgs",
) -> dict[str, Tensor]:
    """2DGS surfel rendering; see `rasterizer_cuda.api.rasterize_surfels` for the outputs. `tiles`
    is the tile rasterizer (this reference, or a compiled backend with the same signature),
    `lowpass` the filter of `surfel_math.filter_offset`."""
    T, normal_world = surfel_transform(means, quats, scales, viewmat, K)
    z_center = T[:, 2, 2]
    visible = _in_depth_range(z_center.detach(), opacities.detach(), near, far)
    T = torch.where(visible[:, None, None], T, torch.eye(3, dtype=T.dtype, device=T.device).expand_as(T))
    xc, yc = projected_center(T)
    offset = filter_offset(T, xc, yc, lowpass)
    box, radius = surfel_bounds(T, opacities, offset, width, height)
    screen_offset = torch.zeros(means.shape[0], 2, dtype=means.dtype, device=means.device,
                                requires_grad=torch.is_grad_enabled())
    a, b, c = intersection_planes(T, xc, yc)
    pair_params = torch.cat([a, b, c, T[:, 2], offset[:, None]], dim=1)
    rgb = splat_colors(colors, sh_degree, means, viewmat)
    normal = facing_normal(normal_world, means, viewmat)
    feats = torch.cat([rgb, normal], dim=1)
    image, on_screen = tiles(
        torch.stack([xc, yc], dim=1), opacities, pair_params, feats, box, visible, z_center.detach(),
        "surfel", width, height, near, far, screen_planes=screen_planes(T, xc, yc, screen_offset),
    )
    out = _finish(image, rgb.shape[1], background)
    out["radii"] = radius * on_screen
    out["means2d"] = screen_offset
    return out


def render_gaussians(
    means: Tensor,
    quats: Tensor | None,
    scales: Tensor | None,
    covars: Tensor | None,
    opacities: Tensor,
    colors: Tensor,
    sh_degree: int | None,
    viewmat: Tensor,
    K: Tensor,
    width: int,
    height: int,
    background: Tensor,
    near: float,
    far: float,
    eps2d: float,
    tiles: TileFn = rasterize_tiles,
    antialiased: bool = False,
) -> dict[str, Tensor]:
    """3D-Gaussian (EWA) rendering; see `rasterizer_cuda.api.rasterize_gaussians`."""
    if covars is None:
        covars = gaussian_covariance(quats, scales)
    center, conic, cov2d, z = project_gaussians(means, covars, viewmat, K, width, height, eps2d)
    if antialiased:
        opacities = opacities * antialias_compensation(cov2d, eps2d)
    visible = _in_depth_range(z.detach(), opacities.detach(), near, far)
    box, radius = gaussian_bounds(cov2d, center, opacities, width, height)
    pair_params = torch.cat([conic, z[:, None]], dim=1)
    rgb = splat_colors(colors, sh_degree, means, viewmat)
    normal = facing_normal(flattest_axis(quats, scales, covars), means, viewmat)
    feats = torch.cat([rgb, normal], dim=1)
    image, on_screen = tiles(
        center, opacities, pair_params, feats, box, visible, z.detach(), "gaussian",
        width, height, near, far,
    )
    out = _finish(image, rgb.shape[1], background)
    out["radii"] = radius * on_screen
    return out
