"""Frames. Camera axes: nerfstudio's transforms.json stores OpenGL camera-to-world matrices
(x right, y up, z back); everything in sugar2d computes in OpenCV axes (x right, y down, z forward).
World: models live in nerfstudio's normalised frame; exports go back to the data's frame here, once."""

from __future__ import annotations

import numpy as np

# c2w_gl = c2w_cv @ FLIP_YZ and c2w_cv = c2w_gl @ FLIP_YZ (the flip is its own inverse)
FLIP_YZ = np.diag([1.0, -1.0, -1.0, 1.0])


def to_original_frame(points: np.ndarray, transform: np.ndarray, scale: float) -> np.ndarray:
    """Points [N,3] from nerfstudio's normalised frame back to the data's original world frame.

    nerfstudio's dataparsers map x_orig to x_ns = scale * (R x_orig + t) with `transform` = [R | t]
    (3x4, `dataparser_transforms.json`); this is the inverse, x_orig = R^T (x_ns / scale - t)."""
    R, t = np.asarray(transform)[:3, :3], np.asarray(transform)[:3, 3]
    return (np.asarray(points) / scale - t) @ R


def rotation_to_original_frame(transform: np.ndarray) -> np.ndarray:
    """The rotation [3,3] that takes directions (normals) from the normalised to the original frame."""
    return np.asarray(transform)[:3, :3].T


def pixel_rays(K: np.ndarray, c2w: np.ndarray, height: int, width: int) -> np.ndarray:
    """Rays through the pixel centres of an OpenCV camera, [H,W,6] float32 (origin, direction) for
    Open3D's ray casting; directions have camera z = 1, so a hit's t is its z-depth."""
    xs, ys = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
    dirs = np.stack([(xs - K[0, 2]) / K[0, 0], (ys - K[1, 2]) / K[1, 1], np.ones_like(xs)], -1) @ c2w[:3, :3].T
    return np.concatenate([np.broadcast_to(c2w[:3, 3], dirs.shape), dirs], -1).astype(np.float32)
