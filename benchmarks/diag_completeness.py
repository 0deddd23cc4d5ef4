"""Where a mesh's completeness error comes from on a sugar2d-synth scene: GT surface samples binned
by how many training views see them (exact GT depth maps), and each bin's share of the mean
GT-to-mesh distance (CPU).

  python benchmarks/diag_completeness.py --scene outputs/bench_stage1/bunny MESH.ply [MESH.ply ...]

A sample counts as seen by a view when it projects inside the image in front of the camera and its
depth is within `--tolerance` of the GT depth at that pixel. Bins: 0, 1-2, 3-5, 6-11, 12+ views.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Iterator

import numpy as np
import open3d as o3d

from sugar2d_method.eval.mesh_metrics import distance_to_surface, sample_surface
from sugar2d_method.eval.oracle import frame_camera, load_transforms

BINS = (0, 1, 3, 6, 12, 10**9)
BIN_LABELS = [f"{lo}-{hi - 1}" if hi < 10**9 else f"{lo}+" for lo, hi in zip(BINS, BINS[1:])]


def bin_masks(count: np.ndarray) -> list:
    """One boolean array per bin of BINS: the points whose view count falls in it."""
    return [(count >= lo) & (count < hi) for lo, hi in zip(BINS, BINS[1:])]


def seen_per_view(scene: Path, points: np.ndarray, tolerance: float) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """Per training view: which points [n,3] it sees as the visible surface (bool [n]) and its
    OpenCV camera-to-world [4,4]."""
    meta = load_transforms(scene)
    depth_dir = scene / meta["sugar2d_synth"]["gt_depth_dir"]
    for frame in meta["frames"]:
        K, c2w = frame_camera(meta, frame)[:2]
        w2c = np.linalg.inv(c2w)
        pc = points @ w2c[:3, :3].T + w2c[:3, 3]
        z = np.where(pc[:, 2] > 0, pc[:, 2], 1.0)
        x, y = K[0, 0] * pc[:, 0] / z + K[0, 2], K[1, 1] * pc[:, 1] / z + K[1, 2]
        depth = np.load(depth_dir / (Path(frame["file_path"]).stem + ".npy"))
        h, w = depth.shape
        inside = (pc[:, 2] > 0) & (x >= 0) & (x < w) & (y >= 0) & (y < h)
        xi, yi = np.clip(x.astype(np.int64), 0, w - 1), np.clip(y.astype(np.int64), 0, h - 1)
        yield inside & (np.abs(depth[yi, xi] - pc[:, 2]) < tolerance), c2w


def view_counts(scene: Path, points: np.ndarray, tolerance: float) -> np.ndarray:
    """Number of training views in which each point is the visible surface."""
    count = np.zeros(len(points), dtype=np.int64)
    for seen, _ in seen_per_view(scene, points, tolerance):
        count += seen
    return count


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", type=Path, required=True)
    ap.add_argument("meshes", type=Path, nargs="+")
    ap.add_argument("--samples", type=int, default=100000)
    ap.add_argument("--tolerance", type=float, default=0.01, help="depth agreement for 'seen' (scene units)")
    args = ap.parse_args()
    meta = load_transforms(args.scene)
    gt = o3d.io.read_triangle_mesh(str(args.scene / meta["sugar2d_synth"]["gt_mesh"]))
    points, _ = sample_surface(np.asarray(gt.vertices), np.asarray(gt.triangles), args.samples, np.random.default_rng(0))
    masks = bin_masks(view_counts(args.scene, points, args.tolerance))
    result = {"bins": BIN_LABELS, "share_of_samples": [float(m.mean()) for m in masks], "meshes": {}}
    for path in args.meshes:
        mesh = o3d.io.read_triangle_mesh(str(path))
        d, _ = distance_to_surface(points, np.asarray(mesh.vertices), np.asarray(mesh.triangles))
        result["meshes"][str(path)] = {"completeness": float(d.mean()),
                                       "per_bin": [float(d[m].sum() / len(d)) for m in masks]}
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
