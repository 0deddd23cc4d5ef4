"""Depth at the image border that few views confirm is left out of the fusion (not in 2DGS).

Where a surface leaves the region the cameras see (a ground running out of the pictures), its last
strip is seen only near the border of one or two images: nothing else constrains it in training,
and the surfels there rise off the surface. Fused, that strip becomes a raised lip along the edge
of the reconstruction (benchmarks/RESULTS.md, realistic scenes: the lip at the edge of the seen
ground). With `border` > 0, a rendered depth pixel within `border` × the image's shorter side of
the image's edge is fused only where at least `min_views` views (itself included) agree with it:
its point projects into another view's image, in front of that camera, where that view's rendered
depth lies within `tol` (the TSDF truncation) of the point's depth there. Pixels farther inside,
and border pixels that enough views confirm (an object's base near the bottom of many close
views), are fused as before. The check needs every view's depth at once, so with `border` > 0 the
views are held in memory (depth, colour: about 7 bytes per pixel per view) instead of streamed.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

View = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]  # depth [H,W], rgb uint8 [H,W,3], K, w2c (OpenCV)


def border_band(height: int, width: int, border: float) -> np.ndarray:
    """[H,W] True within `border` × min(height, width) pixels of the image's edge."""
    band = border * min(height, width)
    rows = np.minimum(np.arange(height), height - 1 - np.arange(height))
    cols = np.minimum(np.arange(width), width - 1 - np.arange(width))
    return np.minimum(rows[:, None], cols[None, :]) < band


def agreeing_views(views: Sequence[View], index: int, rows: np.ndarray, cols: np.ndarray, tol: float) -> np.ndarray:
    """Per pixel (rows, cols) of view `index` (depth > 0 there): how many other views' rendered depths
    agree with its point within `tol` (see the module docstring)."""
    depth, _, K, w2c = views[index]
    z = depth[rows, cols].astype(np.float64)
    cam = np.stack([(cols + 0.5 - K[0, 2]) / K[0, 0] * z, (rows + 0.5 - K[1, 2]) / K[1, 1] * z, z], 1)
    c2w = np.linalg.inv(w2c)
    points = cam @ c2w[:3, :3].T + c2w[:3, 3]
    count = np.zeros(len(z), dtype=np.int64)
    for j, (other, _, Kj, w2cj) in enumerate(views):
        if j == index:
            continue
        local = points @ w2cj[:3, :3].T + w2cj[:3, 3]
        zj = local[:, 2]
        front = zj > 1e-9
        safe = np.where(front, zj, 1.0)
        u = Kj[0, 0] * local[:, 0] / safe + Kj[0, 2]
        v = Kj[1, 1] * local[:, 1] / safe + Kj[1, 2]
        h, w = other.shape
        inside = front & (u >= 0) & (u < w) & (v >= 0) & (v < h)
        seen = np.zeros(len(z))
        seen[inside] = other[v[inside].astype(np.int64), u[inside].astype(np.int64)]
        count += inside & (seen > 0) & (np.abs(seen - zj) < tol)
    return count


def check_border(border: float, min_views: int) -> None:
    """A one-line error unless `border` is a fraction in [0, 0.5) and `min_views` at least 1."""
    if not 0.0 <= border < 0.5:
        raise ValueError(f"mesh.border: expected a fraction of the image's shorter side in [0, 0.5), got {border}")
    if min_views < 1:
        raise ValueError(f"mesh.border_min_views: expected at least 1 view, got {min_views}")


def drop_unconfirmed_border(views: Sequence[View], border: float, min_views: int, tol: float) -> list[View]:
    """The views with the depth of their border pixels that fewer than `min_views` views (the view
    itself included) agree with set to 0 (no depth: not fused); `views` are not modified."""
    check_border(border, min_views)
    if border == 0.0 or min_views == 1:
        return list(views)
    out = []
    for index, (depth, rgb, K, w2c) in enumerate(views):
        rows, cols = np.nonzero(border_band(*depth.shape, border) & (depth > 0))
        unconfirmed = agreeing_views(views, index, rows, cols, tol) < min_views - 1
        kept = depth.copy()
        kept[rows[unconfirmed], cols[unconfirmed]] = 0.0
        out.append((kept, rgb, K, w2c))
    return out
