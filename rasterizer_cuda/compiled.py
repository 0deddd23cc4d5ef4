"""The compiled tile rasterizers (CUDA kernels, or their host build) behind the reference's
`rasterize_tiles` signature, with the hand-written backward wired into autograd.

Per-splat preprocessing (transform matrices, intersection planes, SH colours, screen bounds) stays
the reference's PyTorch code (`reference/rasterize.py`), run on the tensors' device with autograd;
the compiled code does what scales with splat-pixel pairs: tile binning (radix sort on
(tile, depth)), front-to-back compositing and its backward.
"""

from __future__ import annotations

from typing import Callable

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
                height: int, near: float, far: float, layer_tolerance: float):
        image, aux, last, median_pos, sorted_ids, ranges, on_screen, meta = module.rasterize_forward(
            center.detach(), opacities.detach(), pair_params.detach(), feats.detach(), box.detach(), visible,
            depth.detach().float(), kind, width, height, near, far, tile_size, poison, layer_tolerance)
        ctx.module, ctx.kind, ctx.size, ctx.layer_tolerance = module, kind, (width, height, near, far), layer_tolerance
        ctx.save_for_backward(center, opacities, pair_params, feats, image, aux, last, median_pos, sorted_ids, ranges, meta)
        ctx.mark_non_differentiable(on_screen)
        return image, on_screen

    @staticmethod
    def backward(ctx, grad_image: Tensor, _grad_on_screen):
        center, opacities, pair_params, feats, image, aux, last, median_pos, sorted_ids, ranges, meta = ctx.saved_tensors
        width, height, near, far = ctx.size
        g_center, g_opacity, g_params, g_feats = ctx.module.rasterize_backward(
            center.detach(), opacities.detach(), pair_params.detach(), feats.detach(), ctx.kind, width, height, near,
            far, image, aux, last, median_pos, sorted_ids, ranges, meta, grad_image.contiguous(), ctx.layer_tolerance)
        return (None, None, None, None, g_center, g_opacity, g_params, g_feats, None, None, None, None, None, None, None,
                None)


def tile_rasterizer(backend: str, poison: bool = False) -> Callable[..., tuple[Tensor, Tensor]]:
    """`rasterize_tiles` of the compiled `backend` ("cuda" or "host"); `poison` fills the output
    buffers with NaN before the kernels run (tests: every pixel must be written)."""
    module = load(backend)
    tile_size = CUDA_TILE if backend == "cuda" else HOST_TILE

    def rasterize_tiles(center: Tensor, opacities: Tensor, pair_params: Tensor, feats: Tensor, box: Tensor,
                        visible: Tensor, depth: Tensor, kind: str, width: int, height: int, near: float,
                        far: float, layer_tolerance: float = 0.0) -> tuple[Tensor, Tensor]:
        try:
            return _RasterizeTiles.apply(module, KINDS[kind], tile_size, poison, center, opacities, pair_params, feats,
                                         box.double(), visible, depth, width, height, float(near), float(far),
                                         float(layer_tolerance))
        except RuntimeError as exc:
            if backend == "cuda" and _is_launch_failure(exc):
                raise launch_error(exc, center.device) from exc
            raise

    return rasterize_tiles
