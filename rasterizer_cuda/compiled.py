"""The compiled tile rasterizers (CUDA kernels, or their host build) behind the reference's
`rasterize_tiles` signature, with the hand-written backward wired into autograd, and the fused
per-splat preprocessing (`render_surfels` / `render_gaussians`: transform matrices, intersection
planes, screen bounds, depth keys, SH colours and normals in one compiled call, forward and
backward; csrc/preprocess_math.h mirrors the reference's *_math.py function for function).
"""

from __future__ import annotations

from typing import Callable, Optional

import torch
from torch import Tensor

from .build import built_archs, load

KINDS = {"surfel": 0, "gaussian": 1}
MAX_FEATURES = 16  # csrc/rasterize_math.h: colour channels + 3 normal (api.py checks, the extension asserts)
CUDA_TILE = 16
HOST_TILE = 8  # fewer wasted splat-pixel pairs per tile on a CPU than 16


class KernelLaunchError(RuntimeError):
    """A CUDA kernel of rasterizer_cuda could not run on this card (the message names the card, its
    compute capability, what was built and the fix)."""


def launch_error(exc: RuntimeError, device: torch.device) -> KernelLaunchError:
    """`exc` from the CUDA extension as one line naming the card and the fix."""
    index = device.index if device.index is not None else torch.cuda.current_device()
    name, (major, minor) = torch.cuda.get_device_name(index), torch.cuda.get_device_capability(index)
    reason = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
    built = built_archs.get("cuda", "unknown (TORCH_CUDA_ARCH_LIST of the process that built it)")
    return KernelLaunchError(
        f"rasterizer_cuda: the CUDA kernels failed on {name} (compute capability {major}.{minor}; built for "
        f"{built}): {reason}; rebuild for this card with TORCH_CUDA_ARCH_LIST=\"{major}.{minor}+PTX\" "
        f"(delete ~/.cache/torch_extensions/*/sugar2d_rasterizer_cuda or set TORCH_EXTENSIONS_DIR)")


def _is_launch_failure(exc: RuntimeError) -> bool:
    """A CUDA runtime error (R2D_CUDA_CHECK's "rasterizer_cuda: <call> failed: <cuda error>", or torch's
    "CUDA error: ..."): no kernel image, launch failure, illegal address; not an argument check."""
    text = str(exc)
    return "CUDA error" in text or ("rasterizer_cuda: " in text and " failed: " in text)


class _RasterizeTiles(torch.autograd.Function):
    @staticmethod
    def forward(ctx, module, kind: int, tile_size: int, poison: bool, center: Tensor, opacities: Tensor,
                pair_params: Tensor, feats: Tensor, box: Tensor, visible: Tensor, depth: Tensor, width: int,
                height: int, near: float, far: float, layer_tolerance: float, median_anchor: bool,
                screen_planes: Optional[Tensor]):
        image, aux, last, median_pos, sorted_ids, ranges, on_screen, meta = module.rasterize_forward(
            center.detach(), opacities.detach(), pair_params.detach(), feats.detach(), box.detach(), visible,
            depth.detach().float(), kind, width, height, near, far, tile_size, poison, layer_tolerance,
            median_anchor)
        ctx.module, ctx.kind, ctx.size = module, kind, (width, height, near, far)
        ctx.layers = (layer_tolerance, median_anchor)
        ctx.planes = screen_planes is not None
        ctx.box = None if center.is_cuda else box  # the host build's backward skips pairs outside the box, as its forward
        ctx.save_for_backward(center, opacities, pair_params, feats, image, aux, last, median_pos, sorted_ids, ranges, meta)
        ctx.mark_non_differentiable(on_screen)
        return image, on_screen

    @staticmethod
    def backward(ctx, grad_image: Tensor, _grad_on_screen):
        center, opacities, pair_params, feats, image, aux, last, median_pos, sorted_ids, ranges, meta = ctx.saved_tensors
        width, height, near, far = ctx.size
        g_center, g_opacity, g_params, g_feats, g_planes = ctx.module.rasterize_backward(
            center.detach(), opacities.detach(), pair_params.detach(), feats.detach(), ctx.kind, width, height, near,
            far, image, aux, last, median_pos, sorted_ids, ranges, meta, grad_image.contiguous(), *ctx.layers,
            ctx.planes, *(() if ctx.box is None else (ctx.box,)))
        return (None, None, None, None, g_center, g_opacity, g_params, g_feats, None, None, None, None, None, None, None,
                None, None, g_planes if ctx.planes else None)


def tile_rasterizer(backend: str, poison: bool = False) -> Callable[..., tuple[Tensor, Tensor]]:
    """`rasterize_tiles` of the compiled `backend` ("cuda" or "host"); `poison` fills the output
    buffers with NaN before the kernels run (tests: every pixel must be written)."""
    module = load(backend)
    tile_size = CUDA_TILE if backend == "cuda" else HOST_TILE

    def rasterize_tiles(center: Tensor, opacities: Tensor, pair_params: Tensor, feats: Tensor, box: Tensor,
                        visible: Tensor, depth: Tensor, kind: str, width: int, height: int, near: float,
                        far: float, layer_tolerance: float = 0.0, layer_anchor: str = "nearest",
                        screen_planes: Optional[Tensor] = None) -> tuple[Tensor, Tensor]:
        try:
            return _RasterizeTiles.apply(module, KINDS[kind], tile_size, poison, center, opacities, pair_params, feats,
                                         box.double(), visible, depth, width, height, float(near), float(far),
                                         float(layer_tolerance), layer_anchor == "median", screen_planes)
        except RuntimeError as exc:
            if backend == "cuda" and _is_launch_failure(exc):
                raise launch_error(exc, center.device) from exc
            raise

    return rasterize_tiles


LOWPASS_CODES = {"2dgs": 0, "coverage": 1, "none": 2}


class _Preprocess(torch.autograd.Function):
    """The fused per-splat preprocessing (csrc/preprocess_math.h): centres, pair parameters,
    features (colours + camera-facing normals) and opacities (differentiable), boxes, visibility,
    sort depths and radii (not), and the zero screen planes (differentiable) whose gradient, from the
    tiles, gives `screen_offset` 2DGS's densification gradient (reference: surfel_math.screen_planes;
    under lowpass "2dgs" the pair parameters' own A, B, C gradient is that, so the tiles skip it)."""

    @staticmethod
    def forward(ctx, module, config: tuple, means: Tensor, quats: Tensor, scales: Tensor, opacities: Tensor,
                colors: Tensor, screen_offset: Tensor, viewmat: Tensor, K: Tensor):
        inputs = [t.detach() for t in (means, quats, scales, opacities, colors, viewmat, K)]
        outputs = module.preprocess_forward(*inputs, *config)
        planes = torch.zeros(means.shape[0], 9, dtype=means.dtype, device=means.device)  # surfel_math.screen_planes
        ctx.module, ctx.config = module, config
        ctx.shapes = [t.shape for t in (*outputs[:4], planes)]  # of the differentiable outputs
        # under 2DGS's filter every pair that uses A, B, C is one the screen planes count, so
        # render_surfels does not give the tiles the planes: their gradient is A, B, C's
        ctx.planes_are_abc = config[0] == KINDS["surfel"] and config[6] == LOWPASS_CODES["2dgs"]
        ctx.save_for_backward(*inputs)
        ctx.mark_non_differentiable(*outputs[4:])
        return (*outputs, planes)

    @staticmethod
    def backward(ctx, g_center, g_params, g_feats, g_opacity, _box, _visible, _depth, _radius, g_planes):
        saved = ctx.saved_tensors
        grads = [torch.zeros(shape, dtype=saved[0].dtype, device=saved[0].device) if g is None else g
                 for g, shape in zip((g_center, g_params, g_feats, g_opacity, g_planes), ctx.shapes)]
        if ctx.planes_are_abc:
            grads[4] = grads[1][:, :9]
        g_means, g_quats, g_scales, g_opacities, g_colors, g_screen = ctx.module.preprocess_backward(
            *saved, *ctx.config, *grads)
        return None, None, g_means, g_quats, g_scales, g_opacities, g_colors, g_screen, None, None


def _preprocess(backend: str, kind: str, means: Tensor, quats: Tensor, scales: Tensor, opacities: Tensor,
                colors: Tensor, sh_degree, screen_offset: Tensor, viewmat: Tensor, K: Tensor, width: int, height: int,
                near: float, far: float, lowpass: str = "2dgs", eps2d: float = 0.3, antialiased: bool = False):
    config = (KINDS[kind], -1 if sh_degree is None else int(sh_degree), int(width), int(height), float(near),
              float(far), LOWPASS_CODES[lowpass], float(eps2d), bool(antialiased))
    try:
        return _Preprocess.apply(load(backend), config, means, quats, scales, opacities, colors, screen_offset,
                                 viewmat, K)
    except RuntimeError as exc:
        if backend == "cuda" and _is_launch_failure(exc):
            raise launch_error(exc, means.device) from exc
        raise


def render_surfels(backend: str, means: Tensor, quats: Tensor, scales: Tensor, opacities: Tensor, colors: Tensor,
                   sh_degree, viewmat: Tensor, K: Tensor, width: int, height: int, background: Tensor, near: float,
                   far: float, tiles, lowpass: str = "2dgs") -> dict[str, Tensor]:
    """`reference.rasterize.render_surfels` with the per-splat preprocessing fused into one compiled
    call of `backend` ("cuda" or "host"); the camera gets no gradient (api.py then uses the reference's)."""
    from .reference.rasterize import _finish

    screen_offset = torch.zeros(means.shape[0], 2, dtype=means.dtype, device=means.device,
                                requires_grad=torch.is_grad_enabled())
    center, params, feats, opac, box, visible, depth, radius, planes = _preprocess(
        backend, "surfel", means, quats, scales, opacities, colors, sh_degree, screen_offset, viewmat, K, width,
        height, near, far, lowpass=lowpass)
    extra = {} if lowpass == "2dgs" else {"screen_planes": planes}
    image, on_screen = tiles(center, opac, params, feats, box, visible, depth, "surfel", width, height, near, far,
                             **extra)
    out = _finish(image, feats.shape[1] - 3, background)
    out["radii"] = radius * on_screen
    out["means2d"] = screen_offset
    return out


def render_gaussians(backend: str, means: Tensor, quats: Tensor, scales: Tensor, opacities: Tensor, colors: Tensor,
                     sh_degree, viewmat: Tensor, K: Tensor, width: int, height: int, background: Tensor, near: float,
                     far: float, eps2d: float, tiles, antialiased: bool = False) -> dict[str, Tensor]:
    """`reference.rasterize.render_gaussians` (quats and scales, no precomputed covariance) with the
    preprocessing fused, as `render_surfels`."""
    from .reference.rasterize import _finish

    screen_offset = torch.zeros(means.shape[0], 2, dtype=means.dtype, device=means.device)
    center, params, feats, opac, box, visible, depth, radius, _planes = _preprocess(
        backend, "gaussian", means, quats, scales, opacities, colors, sh_degree, screen_offset, viewmat, K, width,
        height, near, far, eps2d=eps2d, antialiased=antialiased)
    image, on_screen = tiles(center, opac, params, feats, box, visible, depth, "gaussian", width, height, near, far)
    out = _finish(image, feats.shape[1] - 3, background)
    out["radii"] = radius * on_screen
    return out
