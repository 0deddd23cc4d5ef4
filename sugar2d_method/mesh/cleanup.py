"""Mesh clean-up after marching cubes (2DGS `post_process_mesh`), optionally keeping every
component the training views see."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional, Sequence

import numpy as np
import open3d as o3d

from sugar2d_method.frames import pixel_rays

ViewCamera = tuple[np.ndarray, np.ndarray, int, int]  # K [3,3], world-to-camera (OpenCV) [4,4], height, width
SEEN_DENSITY = 0.1  # a smaller component stays when the views see it at least this densely (pixels per
# triangle) relative to the largest component(s): pieces of the surface, not fringes seen edge-on


@dataclass
class SeenBy:
    """The views whose seen components stay. `floor` (pixels per triangle a smaller component needs)
    is set by the first clean-up that uses it, from that mesh's largest component(s): a later one
    (after the object crop has cut the ground away) judges the pieces as the first did."""

    cameras: Sequence[ViewCamera]
    floor: Optional[float] = None


def seen_pixels(mesh: o3d.geometry.TriangleMesh, labels: np.ndarray, count: int,
                cameras: Sequence[ViewCamera]) -> np.ndarray:
    """Per component (`labels` per triangle, `count` components): how many pixels of `cameras` see
    it first (ray-cast through the pixel centres)."""
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
    hits = np.zeros(count, dtype=np.int64)
    for K, w2c, h, w in cameras:
        rays = pixel_rays(K, np.linalg.inv(w2c), h, w).reshape(-1, 6)
        ids = scene.cast_rays(o3d.core.Tensor(rays))["primitive_ids"].numpy()
        ids = ids[ids != o3d.t.geometry.RaycastingScene.INVALID_ID]
        hits += np.bincount(labels[ids], minlength=count)
    return hits


def keep_largest_components(mesh: o3d.geometry.TriangleMesh, count: int = 1, min_triangles: int = 50,
                            seen_by: Optional[SeenBy] = None) -> o3d.geometry.TriangleMesh:
    """Keep the `count` largest connected components (ties included) that have at least
    `min_triangles` triangles; with `seen_by`, also every other component of at least
    `min_triangles` that its views see first with at least `seen_by.floor` pixels per triangle
    (unset: `SEEN_DENSITY` × the largest ones', then recorded): pieces of the surface cut off from
    the largest one stay; shells hidden inside the surface, which no view sees, and fragments seen
    only edge-on go. Drops unreferenced vertices and degenerate triangles."""
    if count < 1:
        raise ValueError(f"cleanup count: expected >= 1, got {count}")
    mesh = o3d.geometry.TriangleMesh(mesh)
    labels, sizes, _ = mesh.cluster_connected_triangles()
    labels, sizes = np.asarray(labels), np.asarray(sizes)
    if len(sizes) == 0:
        return mesh
    threshold = max(np.sort(sizes)[::-1][min(count, len(sizes)) - 1], min_triangles)
    keep = sizes >= threshold
    if seen_by is not None:
        hits = seen_pixels(mesh, labels, len(sizes), seen_by.cameras)
        if seen_by.floor is None:
            seen_by.floor = SEEN_DENSITY * float(hits[keep].sum()) / float(sizes[keep].sum())
        keep |= (sizes >= min_triangles) & (hits > 0) & (hits >= seen_by.floor * sizes)
    mesh.remove_triangles_by_mask(~keep[labels])
    mesh.remove_unreferenced_vertices()
    mesh.remove_degenerate_triangles()
    return mesh
