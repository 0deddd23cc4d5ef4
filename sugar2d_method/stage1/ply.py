"""The 2DGS `.ply` layout of surfels (2DGS `save_ply`): x, y, z, nx, ny, nz (zeros), f_dc_0..2,
f_rest_* (channel-major, as 3DGS), opacity (logit), scale_0..1 (log), rot_0..3 (w, x, y, z)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import torch
from torch import nn


def surfel_ply_array(params: nn.ParameterDict) -> np.ndarray:
    """Structured float32 array with one row per surfel, 2DGS field names and order."""
    with torch.no_grad():
        n = params["means"].shape[0]
        rest = params["features_rest"].transpose(1, 2).reshape(n, -1)
        cols = [("x", params["means"][:, 0]), ("y", params["means"][:, 1]), ("z", params["means"][:, 2])]
        cols += [(k, torch.zeros(n)) for k in ("nx", "ny", "nz")]
        cols += [(f"f_dc_{i}", params["features_dc"][:, i]) for i in range(3)]
        cols += [(f"f_rest_{i}", rest[:, i]) for i in range(rest.shape[1])]
        cols += [("opacity", params["opacities"][:, 0])]
        cols += [(f"scale_{i}", params["scales"][:, i]) for i in range(2)]
        cols += [(f"rot_{i}", params["quats"][:, i]) for i in range(4)]
        arr = np.empty(n, dtype=[(name, "<f4") for name, _ in cols])
        for name, col in cols:
            arr[name] = col.detach().cpu().float().numpy()
    return arr


def write_surfels_ply(params: nn.ParameterDict, path: Path) -> None:
    """Binary little-endian PLY of the surfels, written to a temporary file and renamed."""
    arr = surfel_ply_array(params)
    header = ["ply", "format binary_little_endian 1.0", f"element vertex {len(arr)}"]
    header += [f"property float {name}" for name in arr.dtype.names] + ["end_header"]
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "wb") as f:
        f.write(("\n".join(header) + "\n").encode("ascii"))
        f.write(arr.tobytes())
    os.replace(tmp, path)
