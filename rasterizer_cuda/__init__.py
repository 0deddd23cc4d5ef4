"""rasterizer_cuda: differentiable surfel (2DGS) and 3D-Gaussian rasterizers behind one API.

Needs only torch. The PyTorch reference backend (`backend="torch"`) is exact and runs anywhere.
"""

from .api import GaussianRender, SurfelRender, normal_from_depth, rasterize_gaussians, rasterize_surfels

__all__ = [
    "GaussianRender",
    "SurfelRender",
    "normal_from_depth",
    "rasterize_gaussians",
    "rasterize_surfels",
]
