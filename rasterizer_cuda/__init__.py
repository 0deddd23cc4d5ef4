"""rasterizer_cuda: differentiable surfel (2DGS) and 3D-Gaussian rasterizers behind one API.

Needs only torch. The PyTorch reference backend (`backend="torch"`) is exact and runs anywhere; the
compiled backends (`"cuda"` kernels, `"host"` build of their math) are torch extensions built on
first use (`python -m rasterizer_cuda.build`).
"""

from .api import GaussianRender, SurfelRender, normal_from_depth, rasterize_gaussians, rasterize_surfels

__all__ = [
    "GaussianRender",
    "SurfelRender",
    "normal_from_depth",
    "rasterize_gaussians",
    "rasterize_surfels",
]
