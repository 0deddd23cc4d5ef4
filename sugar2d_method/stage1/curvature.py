"""The curvature of a prior normal map, per pixel (not in the paper).

A monocular normal map has per-pixel noise (several degrees) on top of the surface's shape, so the
normals are box-filtered over `CURV_SMOOTH` pixels first and their change is measured over
±`CURV_STEP` pixels: κ = |dn/dpixel| in radians per pixel, the change of the normal from one pixel to
the next. On a sphere of radius R seen face-on from depth D with focal length f it is D / (f R); on a
plane it is 0 up to the noise left after the filter. Where the stencil leaves the image or meets a
pixel without a prior, and below `CURV_FLAT`, κ is 0. A depth edge, where one surface occludes
another, reads as curved.
`curvature_weights` turns κ into weights of mean 1 over the view, (1 + κ/κ̄)/2, which the
initialisation's sampling and the densification's statistic use.
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import uniform_filter

CURV_SMOOTH = 5  # the prior normals are box-filtered over this many pixels
CURV_STEP = 4  # ... and their change is measured over ±this many pixels
CURV_FLAT = 1e-4  # rad/px: below this (a curvature radius of 10 000 pixels, or rounding) a pixel is flat, κ = 0


def normal_curvature(normal: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """κ [H,W] of a prior normal map [H,W,3] on its `valid` [H,W] pixels (see the module docstring)."""
    box = np.stack([uniform_filter(np.where(valid, normal[..., i], 0.0), CURV_SMOOTH, mode="constant")
                    for i in range(3)], axis=-1)
    box /= np.maximum(np.linalg.norm(box, axis=-1, keepdims=True), 1e-12)
    s = CURV_STEP
    sq = np.zeros(valid.shape)
    ok = np.zeros(valid.shape, dtype=bool)
    ok[s:-s, s:-s] = valid[s:-s, s:-s]
    for axis in (0, 1):
        ahead, behind = np.roll(box, -s, axis=axis), np.roll(box, s, axis=axis)
        ok &= np.roll(valid, -s, axis=axis) & np.roll(valid, s, axis=axis)
        sq += (np.linalg.norm(ahead - behind, axis=-1) / (2 * s)) ** 2
    kappa = np.sqrt(sq)
    return np.where(ok & (kappa >= CURV_FLAT), kappa, 0.0)


def curvature_weights(kappa: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """(1 + κ/κ̄)/2 [H,W], κ̄ the mean of κ over the `valid` pixels: mean 1 there, a pixel of the mean
    curvature twice a flat one's weight; 1 off the valid pixels, and everywhere when κ̄ is 0."""
    mean = float(kappa[valid].mean()) if valid.any() else 0.0
    if not mean > 0:
        return np.ones_like(kappa)
    return np.where(valid, (1.0 + kappa / mean) / 2.0, 1.0)
