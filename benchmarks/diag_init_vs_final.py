"""Whether a trained surface's signed error on a sugar2d-synth scene is the error of the init's
plane sweep, place by place (CPU).

Draws stage 1's centre-weighted prior-depth samples on the object (the scene's masks, `--per-image`
per view) and moves them with `init-depth-correction photometric` (`--sweep-surface`, the
neighbours fill), as `diag_init_samples.py` does; each moved sample's signed distance to the GT
surface (negative = inside) in training pixels at the object is its error (within `MAX_ERROR_PX`).
For each mesh, its samples within 2 px of the GT surface get their signed error and, around them,
the mean error of the sweep's samples within `--radius` px: the correlation of the two and the
slope of the mesh's error on the sweep's. Both are also given per bin of the GT's mean curvature
(`diag_offset_bins.CURVATURE_BINS`, median signed error). The sweep is an independent photometric
fit: a mesh whose error follows it where it was not started from it shares what misleads a
photometric fit there.

  python benchmarks/diag_init_vs_final.py --scene outputs/real/cow [--sweep-surface plane|chord|auto]
      [--photos outputs/real/cow_diffuse] [--per-image 2000] [--radius 2 4] MESH.ply [MESH.ply ...]

`--photos SCENE`: sweep on another scene's photos (the same cameras and priors, e.g. one rendered
without highlights).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import open3d as o3d
from scipy.spatial import cKDTree

from diag_depth_spread import robust
from diag_init_samples import _drawable, scene_views
from diag_offset_bins import CURVATURE_BINS, CURVATURE_RADIUS_PX, bin_labels, gt_curvature
from sugar2d_method.eval.mesh_metrics import sample_surface, surface_distances
from sugar2d_method.eval.object_crop import ObjectRegion, crop_object, object_centre, pixel_footprint
from sugar2d_method.eval.oracle import load_transforms
from sugar2d_method.stage1 import init

MAX_ERROR_PX = 3.0  # the sweep's samples further off the GT (wrong matches, other surfaces) are left out
MESH_NEAR_PX = 2.0  # the mesh's samples within this of the GT surface are compared
MIN_NEIGHBOURS = 3  # a mesh sample needs this many sweep samples within the radius


def curvature_medians(gt_v: np.ndarray, gt_f: np.ndarray, points: np.ndarray, error: np.ndarray, pixel: float) -> list:
    h = gt_curvature(gt_v, gt_f, points, CURVATURE_RADIUS_PX * pixel) * pixel
    return [float(np.median(error[m])) if m.sum() >= 30 else None
            for m in ((h >= lo) & (h < hi) for lo, hi in zip(CURVATURE_BINS, CURVATURE_BINS[1:]))]


def sweep_errors(scene: Path, photos: Path, surface: str, per_image: int, gt_v, gt_f, pixel: float):
    """The moved object samples [n,3] and their signed errors [n] (px)."""
    views, _, masks = scene_views(scene)
    if photos != scene:
        for view, other in zip(views, scene_views(photos)[0]):
            view.image[:] = other.image
    rng = np.random.default_rng(0)
    points = []
    for i, view in enumerate(views):
        h, w = view.depth.shape
        rows, cols = init.sample_centre_pixels(w, h, per_image, _drawable(view, False), rng)
        on = masks[i][rows, cols]
        rows, cols = rows[on], cols[on]
        world, _ = init.backproject(view, rows, cols)
        factor = init.photometric_correction(views, i, rows, cols, surface, fill="neighbours")
        ok = np.isfinite(factor)
        centre = view.c2w[:3, 3]
        points.append(centre + (world[ok] - centre) * factor[ok, None])
    points = np.concatenate(points)
    _, normals, signed = surface_distances(points, gt_v, gt_f)
    error = signed / pixel
    keep = np.abs(error) < MAX_ERROR_PX
    return points[keep], error[keep], (points - signed[:, None] * normals)[keep]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scene", type=Path, required=True)
    ap.add_argument("meshes", type=Path, nargs="+")
    ap.add_argument("--photos", type=Path, help="sweep on this scene's photos (default: the scene's own)")
    ap.add_argument("--sweep-surface", choices=["plane", "chord", "auto"], default="plane")
    ap.add_argument("--per-image", type=int, default=2000)
    ap.add_argument("--radius", type=float, nargs="+", default=[2.0, 4.0], help="px around each mesh sample")
    ap.add_argument("--samples", type=int, default=40000)
    args = ap.parse_args()
    meta = load_transforms(args.scene)
    gt = o3d.io.read_triangle_mesh(str(args.scene / meta["sugar2d_synth"]["gt_mesh"]))
    gt_v, gt_f = np.asarray(gt.vertices), np.asarray(gt.triangles)
    region = ObjectRegion.from_meta(meta)
    gt_c = crop_object(gt_v, gt_f, region) if region is not None else gt_f
    pixel = pixel_footprint(meta, object_centre(region, gt_v))
    points, error, on_gt = sweep_errors(args.scene, args.photos or args.scene, args.sweep_surface, args.per_image,
                                        gt_v, gt_c, pixel)
    tree = cKDTree(points)
    print(json.dumps({"sweep": {"surface": args.sweep_surface, "photos": str(args.photos or args.scene),
                                "samples": int(len(error)), "median_px": float(np.median(error)),
                                "robust_std_px": robust(error)["rstd"], "curvature_bins": bin_labels("curvature"),
                                "per_curvature_median_px": curvature_medians(gt_v, gt_c, on_gt, error, pixel)}}), flush=True)
    for path in args.meshes:
        mesh = o3d.io.read_triangle_mesh(str(path))
        v, f = np.asarray(mesh.vertices), np.asarray(mesh.triangles)
        f = crop_object(v, f, region) if region is not None else f
        pts, _ = sample_surface(v, f, args.samples, np.random.default_rng(0))
        d, normals, signed = surface_distances(pts, gt_v, gt_c)
        near = d < MESH_NEAR_PX * pixel
        pts, s, foot = pts[near], signed[near] / pixel, (pts - signed[:, None] * normals)[near]
        row = {"mesh": str(path), "median_px": float(np.median(s)), "robust_std_px": robust(s)["rstd"],
               "per_curvature_median_px": curvature_medians(gt_v, gt_c, foot, s, pixel)}
        for r in args.radius:
            local = np.array([error[j].mean() if len(j) >= MIN_NEIGHBOURS else np.nan
                              for j in tree.query_ball_point(pts, r * pixel)])
            ok = np.isfinite(local)
            row[f"r{r:g}px"] = {"covered": float(ok.mean()), "correlation": float(np.corrcoef(s[ok], local[ok])[0, 1]),
                                "slope": float(np.polyfit(local[ok], s[ok], 1)[0]), "sweep_local_robust_std_px": robust(local[ok])["rstd"]}
        print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
