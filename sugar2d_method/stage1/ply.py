"""Gaussian `.ply` files in the 3DGS/2DGS layout (2DGS `save_ply`): x, y, z, nx, ny, nz (zeros),
f_dc_0..2, f_rest_* (channel-major, as 3DGS), opacity (logit), scale_0..k-1 (log; k = 2 for
surfels, 3 for 3D Gaussians), rot_0..3 (w, x, y, z)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Mapping

import numpy as np
import torch
from torch import Tensor


def gaussian_ply_array(params: Mapping[str, Tensor]) -> np.ndarray:
    """Structured float32 array with one row per Gaussian, in the 3DGS field order."""
    with torch.no_grad():
        n = params["means"].shape[0]
        rest = params["features_rest"].transpose(1, 2).reshape(n, -1)
        cols = [("x", params["means"][:, 0]), ("y", params["means"][:, 1]), ("z", params["means"][:, 2])]
        cols += [(k, torch.zeros(n)) for k in ("nx", "ny", "nz")]
        cols += [(f"f_dc_{i}", params["features_dc"][:, i]) for i in range(3)]
        cols += [(f"f_rest_{i}", rest[:, i]) for i in range(rest.shape[1])]
        cols += [("opacity", params["opacities"][:, 0])]
        cols += [(f"scale_{i}", params["scales"][:, i]) for i in range(params["scales"].shape[1])]
        cols += [(f"rot_{i}", params["quats"][:, i]) for i in range(4)]
        arr = np.empty(n, dtype=[(name, "<f4") for name, _ in cols])
        for name, col in cols:
            arr[name] = col.detach().cpu().float().numpy()
    return arr


def write_gaussians_ply(params: Mapping[str, Tensor], path: Path) -> None:
    """Binary little-endian PLY of the Gaussians, written to a temporary file and renamed."""
    arr = gaussian_ply_array(params)
    header = ["ply", "format binary_little_endian 1.0", f"element vertex {len(arr)}"]
    header += [f"property float {name}" for name in arr.dtype.names] + ["end_header"]
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "wb") as f:
        f.write(("\n".join(header) + "\n").encode("ascii"))
        f.write(arr.tobytes())
    os.replace(tmp, path)
