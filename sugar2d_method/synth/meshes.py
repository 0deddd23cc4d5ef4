"""Ground-truth meshes that ship with installed packages, loaded and normalised."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import numpy as np
import trimesh

# pymeshlab's wheel ships these real meshes (tests/sample_meshes); the bunny is the Stanford scan.
BUNDLED = {
    "bunny": "bunny10k_textured.obj",  # 10k faces, with UVs
    "bunny-hires": "bunny.obj",  # 56k faces, watertight
    "cow": "cow.obj",
    "airplane": "airplane.obj",
    "bone": "bone.ply",
}


@dataclass
class GTMesh:
    """A mesh centred at the origin with bounding-sphere radius 1, and its per-vertex UVs if any."""

    vertices: np.ndarray  # [V,3] float64
    faces: np.ndarray  # [F,3] int64
    uvs: Optional[np.ndarray]  # [V,2] or None (then textures are mapped tri-planarly)
    source: str


def bundled_mesh_path(name: str) -> Path:
    import pymeshlab

    if name not in BUNDLED:
        raise ValueError(f"--mesh: unknown mesh {name!r}; bundled meshes are {', '.join(BUNDLED)} (or give a file path)")
    return Path(pymeshlab.__file__).parent / "tests" / "sample_meshes" / BUNDLED[name]


def load_gt_mesh(name_or_path: str) -> GTMesh:
    """Load a bundled mesh by name or any mesh file trimesh reads; centre it and scale it to radius 1."""
    path = Path(name_or_path)
    if not path.suffix:
        path = bundled_mesh_path(name_or_path)
    if not path.is_file():
        raise ValueError(f"--mesh: no such mesh file {path}")
    try:
        mesh = trimesh.load(path, force="mesh", process=False)
    except Exception as exc:  # trimesh raises many types for unreadable files
        raise ValueError(f"--mesh: cannot read {path} as a mesh ({exc})") from exc
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise ValueError(f"--mesh: {path} contains no triangles")
    v = np.asarray(mesh.vertices, dtype=np.float64)
    center = (v.min(0) + v.max(0)) / 2
    radius = np.linalg.norm(v - center, axis=1).max()
    uv = getattr(mesh.visual, "uv", None)
    uvs = np.asarray(uv, dtype=np.float64) if uv is not None and len(uv) == len(v) else None
    return GTMesh((v - center) / radius, np.asarray(mesh.faces, dtype=np.int64), uvs, str(path))
