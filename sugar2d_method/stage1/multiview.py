"""Multi-view photometric consistency of the rendered surface (not in 2D-SuGaR: PGSR's L_mvrgb).

Each step, up to `count` pixels of the training view are drawn where the rendering is opaque over
the whole patch (alpha ≥ 0.5: the patch lies on the rendered surface) and the photo has texture
(its `PATCH`×`PATCH` grey std reaches `MIN_STD`). The patch around each pixel is put on the rendered
surface: with `surface="depth"` at each patch pixel's own rendered depth, with `surface="plane"`
(PGSR) on the plane of the pixel's rendered depth and normal (a plane lies behind a curved surface
by about ⟨r²⟩/2 × its curvature, as the plane sweep's patch does, `init.py`). It is projected into
the view's `NEIGHBOURS` nearest training views (optical-axis angle, as the plane sweep chooses them)
and their grey photos are sampled there (bilinear). The loss is 1 − NCC of the view's patch and
each warped patch, the best `BEST` neighbours averaged per pixel (a neighbour that is occluded
there, sees a highlight or does not see the pixel scores low and is left out), then averaged over
the pixels that `BEST` neighbours see.

The gradient reaches the surfels through the rendered depth (and, on the plane, the normal), which
moves the warped patches: the surface is pulled to where the photos agree, which the view's own
photometric loss constrains only through the colours the surfels learn.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional, Sequence

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

from .init import PH_MIN_STD, nearest_views

PATCH = 7  # patch side in pixels (PGSR and the plane sweep: 7×7)
NEIGHBOURS = 4  # views compared per pixel
BEST = 2  # ... the best this many NCCs averaged (occlusion, highlights)
MIN_STD = PH_MIN_STD  # a pixel's patch has texture where its grey std reaches this (images in [0, 1])
MAX_SLANT = 2.0  # a patch pixel's depth on the plane is clamped within [1/this, this] × the centre's (grazing planes)
UNSEEN = -2.0  # the score of a neighbour the patch falls outside of (below any NCC)


@dataclass
class TrainingViews:
    """The training photos in grey and their cameras (OpenCV axes, the model's frame)."""

    grey: Tensor  # [N,H,W] in [0, 1]
    K: Tensor  # [N,3,3]
    c2w: Tensor  # [N,4,4]
    neighbours: list[list[int]]  # per view, the nearest views by optical-axis angle

    @classmethod
    def from_arrays(cls, images: Sequence[np.ndarray], Ks: Sequence[np.ndarray], c2ws: Sequence[np.ndarray],
                    device: torch.device | str = "cpu") -> "TrainingViews":
        """From RGB images [H,W,3] (uint8 or floats in [0, 1]), intrinsics [3,3] and c2w [4,4]."""
        if not images:
            raise ValueError("multi-view consistency: no training views")
        shapes = {tuple(np.asarray(im).shape[:2]) for im in images}
        if len(shapes) != 1:
            raise ValueError(f"multi-view consistency: the training images differ in size ({sorted(shapes)}); expected one size")
        greys = []
        for im in images:
            a = np.asarray(im)
            a = a.astype(np.float32) / 255.0 if a.dtype == np.uint8 else a.astype(np.float32)
            greys.append(a[..., :3].mean(-1))
        c2w = np.stack([np.asarray(c, dtype=np.float64) for c in c2ws])
        return cls(torch.as_tensor(np.stack(greys), device=device),
                   torch.as_tensor(np.stack(Ks), dtype=torch.float32, device=device),
                   torch.as_tensor(c2w, dtype=torch.float32, device=device),
                   [nearest_views(list(c2w), i, NEIGHBOURS) for i in range(len(c2w))])


def textured_pixels(grey: Tensor, alpha: Tensor) -> Tensor:
    """[H,W] bool: the patch inside the image, opaque (alpha [H,W] ≥ 0.5 at every patch pixel), its grey
    std ≥ `MIN_STD`."""
    half = PATCH // 2
    g = grey[None, None]
    opaque = -F.max_pool2d(-alpha[None, None], PATCH, stride=1, padding=half)[0, 0]
    mean = F.avg_pool2d(g, PATCH, stride=1, padding=half, count_include_pad=False)[0, 0]
    sq = F.avg_pool2d(g * g, PATCH, stride=1, padding=half, count_include_pad=False)[0, 0]
    std = (sq - mean * mean).clamp_min(0).sqrt()
    ok = (opaque >= 0.5) & (std >= MIN_STD)
    ok[:half], ok[-half:], ok[:, :half], ok[:, -half:] = False, False, False, False
    return ok


def patch_ncc(ref: Tensor, other: Tensor) -> Tensor:
    """NCC [P] of patches ref, other [P,Q]; 0 where either is flat."""
    a = ref - ref.mean(-1, keepdim=True)
    b = other - other.mean(-1, keepdim=True)
    denom = (a.pow(2).sum(-1) * b.pow(2).sum(-1)).clamp_min(1e-12).sqrt()
    return (a * b).sum(-1) / denom


def multiview_ncc_loss(depth: Tensor, normal_cam: Tensor, alpha: Tensor, index: int, views: TrainingViews,
                       count: int, generator: Optional[torch.Generator] = None, surface: str = "depth") -> Tensor:
    """Mean 1 − NCC (see the module docstring) of view `index`'s rendered z-depth [H,W,1], camera-frame
    normal [H,W,3] and alpha [H,W,1]; 0 (with a graph) where no pixel qualifies."""
    if surface not in ("plane", "depth"):
        raise ValueError(f"multiview_surface: expected 'plane' or 'depth', got {surface!r}")
    zero = depth.sum() * 0.0
    neighbours = views.neighbours[index]
    if len(neighbours) < BEST:
        return zero
    grey = views.grey[index]
    h, w = grey.shape
    ok = textured_pixels(grey, alpha[..., 0].detach())
    flat = torch.nonzero(ok.reshape(-1))[:, 0]
    if len(flat) == 0:
        return zero
    if len(flat) > count:
        flat = flat[torch.randperm(len(flat), generator=generator)[:count].to(flat.device)]
    rows, cols = flat // w, flat % w
    half = PATCH // 2
    off = torch.arange(-half, half + 1, device=depth.device)
    dv, du = [a.reshape(-1) for a in torch.meshgrid(off, off, indexing="ij")]  # [Q]
    pr, pc = rows[:, None] + dv[None], cols[:, None] + du[None]  # [P,Q]
    ref = grey[pr, pc]  # [P,Q]
    Kinv = torch.linalg.inv(views.K[index])
    ones = torch.ones_like(pr, dtype=torch.float32)
    rays = torch.stack([pc.float() + 0.5, pr.float() + 0.5, ones], -1) @ Kinv.T  # [P,Q,3]
    d = depth[rows, cols, 0]  # [P]
    if surface == "depth":
        z_patch = depth[pr, pc, 0]  # [P,Q] each patch pixel at its rendered depth
    else:  # the centre pixel's plane
        n = normal_cam[rows, cols]
        n = n / n.norm(dim=-1, keepdim=True).clamp_min(1e-8)
        ray0 = rays[:, half * PATCH + half]  # [P,3]
        slant = (n * ray0).sum(-1, keepdim=True) / (n[:, None] * rays).sum(-1)  # [P,Q], 1 at the centre
        slant = torch.where(torch.isfinite(slant), slant, torch.ones_like(slant)).clamp(1 / MAX_SLANT, MAX_SLANT)
        z_patch = d[:, None] * slant
    points = rays * z_patch[..., None]  # camera frame
    scores = []
    for j in neighbours:
        rel = torch.linalg.inv(views.c2w[j]) @ views.c2w[index]
        cam = points @ rel[:3, :3].T + rel[:3, 3]
        pix = cam @ views.K[j].T
        z = pix[..., 2]
        u, v = pix[..., 0] / z.clamp_min(1e-9), pix[..., 1] / z.clamp_min(1e-9)
        grid = torch.stack([2 * u / w - 1, 2 * v / h - 1], -1).reshape(1, -1, 1, 2)
        vals = F.grid_sample(views.grey[j][None, None], grid, mode="bilinear", padding_mode="border",
                             align_corners=False).reshape(u.shape)
        inside = ((z > 1e-9) & (u >= 0) & (u < w) & (v >= 0) & (v < h)).all(-1) & (d > 0)
        ncc = patch_ncc(ref, vals)
        scores.append(torch.where(inside, ncc, torch.full_like(ncc, UNSEEN)))
    stacked = torch.stack(scores, -1)  # [P,M]
    best = stacked.topk(BEST, dim=-1).values  # [P,BEST]
    seen = (best > UNSEEN).all(-1)
    if not seen.any():
        return zero
    return (1.0 - best[seen].mean(-1)).mean()
