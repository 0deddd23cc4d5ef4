"""Mesh clean-up after marching cubes (2DGS `post_process_mesh`)."""

from __future__ import annotations

import numpy as np
import open3d as o3d


def keep_largest_components(mesh: o3d.geometry.TriangleMesh, count: int = 1, min_triangles: int = 50) -> o3d.geometry.TriangleMesh:
    """Keep the `count` largest connected components (ties included) that have at least
    `min_triangles` triangles; drop unreferenced vertices and degenerate triangles."""
    if count < 1:
        raise ValueError(f"cleanup count: expected >= 1, got {count}")
    mesh = o3d.geometry.TriangleMesh(mesh)
    labels, sizes, _ = mesh.cluster_connected_triangles()
    labels, sizes = np.asarray(labels), np.asarray(sizes)
    if len(sizes) == 0:
        return mesh
    threshold = max(np.sort(sizes)[::-1][min(count, len(sizes)) - 1], min_triangles)
    mesh.remove_triangles_by_mask(sizes[labels] < threshold)
    mesh.remove_unreferenced_vertices()
    mesh.remove_degenerate_triangles()
    return mesh
