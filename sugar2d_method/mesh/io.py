"""Writing meshes: to the data's original frame (or not), atomically, as .ply or .obj."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import open3d as o3d

from sugar2d_method.frames import rotation_to_original_frame, to_original_frame

MESH_SUFFIXES = (".ply", ".obj")


def mesh_to_original_frame(mesh: o3d.geometry.TriangleMesh, transform: np.ndarray, scale: float) -> o3d.geometry.TriangleMesh:
    """A copy of `mesh` with vertices (and vertex normals) in the original world frame."""
    out = o3d.geometry.TriangleMesh(mesh)
    out.vertices = o3d.utility.Vector3dVector(to_original_frame(np.asarray(mesh.vertices), transform, scale))
    if mesh.has_vertex_normals():
        out.vertex_normals = o3d.utility.Vector3dVector(np.asarray(mesh.vertex_normals) @ rotation_to_original_frame(transform).T)
    return out


def write_mesh(mesh: o3d.geometry.TriangleMesh, path: Path) -> None:
    """Write `mesh` to `path` (.ply or .obj) via a temporary file renamed into place."""
    path = Path(path)
    if path.suffix.lower() not in MESH_SUFFIXES:
        raise ValueError(f"{path}: mesh files must end in {' or '.join(MESH_SUFFIXES)}")
    if len(mesh.triangles) == 0:
        raise ValueError(f"{path}: refusing to write an empty mesh")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.tmp{path.suffix}")
    if not o3d.io.write_triangle_mesh(str(tmp), mesh, write_vertex_colors=True):
        tmp.unlink(missing_ok=True)
        raise OSError(f"cannot write {path}")
    if path.suffix.lower() == ".obj":
        mtl = tmp.with_suffix(".mtl")
        mtl.unlink(missing_ok=True)  # open3d writes an empty material file beside an .obj
    os.replace(tmp, path)
