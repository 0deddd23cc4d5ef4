"""How large a stage-1 run's surfels are on the object against its curvature (CPU).

Flat surfels of one colour on a curved surface are fitted inside it: a disk's colour drawn on its
tangent plane appears shifted towards the limb, and a disk near the silhouette sticks out beyond it,
both as on a surface larger by about sigma² H / 2 (sigma the disk's std, H the mean curvature; a
sphere: sigma² / 2R). This script measures, for the surfels of a trained run that lie on the object
(within 1% of the diagonal of the GT surface, opacity > 0.3, above a synthetic scene's ground):
- their centres' signed distance to the GT (negative = inside), median, in training pixels;
- their std sigma (geometric mean of the two axes), median, in training pixels;
- the GT's mean curvature H at the nearest GT point (the mean of (n_j - n_i)·(p_j - p_i) / |p_j - p_i|²
  over the GT samples within 5 px: 1/R on a sphere; facets' edges count as curvature spread over it);
- sigma² H / 2 per surfel, median and mean, in training pixels: the scale of the curvature bias.

  python benchmarks/diag_surfel_curvature.py --scene SCENE RUN [RUN ...] [--res-scale 0.5]

The pixel is the scene's image pixel at the object (sugar2d-eval's) over --res-scale, the run's
camera-res-scale-factor.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import open3d as o3d
import torch
from diag_surface_offset import _scene_frame, _surfels
from scipy.spatial import cKDTree

from sugar2d_method.eval.mesh_metrics import sample_surface
from sugar2d_method.eval.object_crop import ObjectRegion, object_centre, pixel_footprint
from sugar2d_method.eval.oracle import load_transforms


def run_surfels(run: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Centres (scene frame), axis stds (scene units) and opacities of a run's last checkpoint."""
    g = _surfels(run)
    scale = float(json.loads((run / "dataparser_transforms.json").read_text())["scale"])
    return _scene_frame(run, g["means"].numpy()), np.exp(g["scales"].numpy()) / scale, torch.sigmoid(g["opacities"][:, 0]).numpy()


def mean_curvature(points: np.ndarray, normals: np.ndarray, tree: cKDTree, at: np.ndarray, radius: float) -> np.ndarray:
    """Mean curvature of the sampled surface at the samples `at` (indices), over `radius`."""
    out = np.full(len(at), np.nan)
    for k, i in enumerate(at):
        nb = np.asarray(tree.query_ball_point(points[i], radius))
        d, dn = points[nb] - points[i], normals[nb] - normals[i]
        l2 = (d * d).sum(1)
        ok = l2 > (0.06 * radius) ** 2
        if ok.sum() > 5:
            out[k] = float(np.mean((dn[ok] * d[ok]).sum(1) / l2[ok]))
    return out


def measure(run: Path, scene: Path, res_scale: float, samples: int = 400000) -> dict:
    meta = load_transforms(scene)
    gt = o3d.io.read_triangle_mesh(str(scene / meta.get("sugar2d_synth", {}).get("gt_mesh", "gt_mesh.ply")))
    gv, gf = np.asarray(gt.vertices), np.asarray(gt.triangles)
    region = ObjectRegion.from_meta(meta)
    pixel = pixel_footprint(meta, object_centre(region, gv)) / res_scale
    diagonal = float(np.linalg.norm(gv.max(0) - gv.min(0)))
    means, sigma_axes, opacity = run_surfels(run)
    sdf_scene = o3d.t.geometry.RaycastingScene()
    sdf_scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(gt))
    sdf = sdf_scene.compute_signed_distance(o3d.core.Tensor(means.astype(np.float32))).numpy()
    near = (np.abs(sdf) < 0.01 * diagonal) & (opacity > 0.3)
    if region is not None and region.ground_y is not None:
        near &= means[:, 1] > region.ground_y + 0.02 * diagonal
    points, normals = sample_surface(gv, gf, samples, np.random.default_rng(0))
    tree = cKDTree(points)
    _, nearest = tree.query(means[near])
    H = mean_curvature(points, normals, tree, nearest, 5 * pixel)
    sigma2 = sigma_axes[near].prod(1)
    bias = sigma2 * H / 2 / pixel
    ok = np.isfinite(bias)
    return {"run": str(run), "res_scale": res_scale, "pixel": pixel, "surfels": int(len(means)), "on_object": int(near.sum()),
            "centre_offset_px": float(np.median(sdf[near]) / pixel), "sigma_px": float(np.median(np.sqrt(sigma2)) / pixel),
            "curvature_radius_px": float(1 / np.nanmedian(H) / pixel),
            "sigma2_H_half_px_median": float(np.median(bias[ok])), "sigma2_H_half_px_mean": float(bias[ok].mean())}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", type=Path, nargs="+")
    ap.add_argument("--scene", type=Path, required=True)
    ap.add_argument("--res-scale", type=float, default=1.0, help="the runs' camera-res-scale-factor")
    args = ap.parse_args()
    for run in args.runs:
        print(json.dumps(measure(run, args.scene, args.res_scale)), flush=True)


if __name__ == "__main__":
    main()
