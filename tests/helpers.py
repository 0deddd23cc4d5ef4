"""Small meshes with known geometry shared by the evaluation tests."""

from __future__ import annotations

import numpy as np


def grid_plane(n: int, z: float, lo: float, hi: float) -> tuple[np.ndarray, np.ndarray]:
    """A flat square [lo,hi]^2 at height z as an n x n grid of quads (2 triangles each)."""
    xs = np.linspace(lo, hi, n + 1)
    v = np.array([[x, y, z] for y in xs for x in xs])
    f = []
    for i in range(n):
        for j in range(n):
            a = i * (n + 1) + j
            f += [[a, a + 1, a + n + 2], [a, a + n + 2, a + n + 1]]
    return v, np.array(f)
