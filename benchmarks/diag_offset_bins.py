"""The signed offset of meshes per bin of visibility or shape on a sugar2d-synth scene (CPU).

The predicted mesh's samples within 1% of the diagonal of the GT surface (as `sugar2d-eval mesh`,
cropped to the object on scenes with a ground), binned by a property of their closest GT point;
per bin the median signed distance to the GT surface in training pixels at the object (negative
= inside) and the share of the samples. `--by`:
- `views`: how many training views see the point (exact GT depth maps, `diag_completeness.view_counts`);
- `grazing`: how many of them see it at a grazing angle, |cos(view ray, GT normal)| < `GRAZING_COS`
  (the views for which the point lies near the object's outline);
- `curvature`: the GT surface's mean curvature there in 1/training px (< 0 concave, > 0 convex),
  `gt_curvature` over `CURVATURE_RADIUS_PX`. Also over all the samples (floaters included): each bin's part of the accuracy
(its distances summed over the sample count, so the parts add up to the accuracy), its mean
distance and, on a scene with a ground, its samples' median height above it (/ the diagonal). Optionally a plot of all meshes.

  python benchmarks/diag_offset_bins.py --scene SCENE [--by views|grazing|curvature] [--labels A B]
      [--plot OUT.png] MESH.ply [MESH.ply ...]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import open3d as o3d

from scipy.spatial import cKDTree

from diag_completeness import BIN_LABELS, bin_masks, seen_per_view, view_counts
from diag_surfel_curvature import mean_curvature
from sugar2d_method.eval.mesh_metrics import sample_surface, surface_distances
from sugar2d_method.eval.object_crop import ObjectRegion, crop_object, object_centre, pixel_footprint
from sugar2d_method.eval.oracle import load_transforms

GRAZING_COS = 0.25  # `grazing`: a view sees the point at a grazing angle below this |cos|
GRAZING_BINS = (0, 1, 3, 6, 10, 10**9)
CURVATURE_RADIUS_PX = 3.0  # `curvature`: the neighbourhood the mean curvature is measured over
CURVATURE_BINS = (-np.inf, -0.05, -0.01, 0.01, 0.03, 0.06, np.inf)  # 1/px
CURVATURE_GT_SAMPLES = 400000
AXIS_LABELS = {"views": "training views that see the GT point",
               "grazing": f"views that see it at a grazing angle (|cos| < {GRAZING_COS})",
               "curvature": "GT mean curvature (1/training px; < 0 concave)"}


def _labels(edges) -> list[str]:
    return [f"{lo}-{hi - 1}" if hi < 10**9 else f"{lo}+" for lo, hi in zip(edges, edges[1:])]


def bin_labels(by: str) -> list[str]:
    if by == "views":
        return BIN_LABELS
    if by == "grazing":
        return _labels(GRAZING_BINS)
    return [f"<{hi:g}" if lo == -np.inf else f">{lo:g}" if hi == np.inf else f"{lo:g}..{hi:g}"
            for lo, hi in zip(CURVATURE_BINS, CURVATURE_BINS[1:])]


def grazing_counts(scene: Path, points: np.ndarray, normals: np.ndarray, tolerance: float) -> np.ndarray:
    """Number of training views in which each point [n,3] (unit normals [n,3]) is the visible surface
    and is seen at |cos(ray, normal)| < GRAZING_COS."""
    count = np.zeros(len(points), dtype=np.int64)
    for seen, c2w in seen_per_view(scene, points, tolerance):
        ray = points - c2w[:3, 3]
        cos = np.abs((ray * normals).sum(1)) / np.maximum(np.linalg.norm(ray, axis=1), 1e-12)
        count += seen & (cos < GRAZING_COS)
    return count


def gt_curvature(gt_v: np.ndarray, gt_f: np.ndarray, points: np.ndarray, radius: float) -> np.ndarray:
    """Mean curvature [n] (1/length, > 0 convex) of the GT surface at `points` on it, over `radius`
    (`diag_surfel_curvature.mean_curvature` at each point's nearest GT sample: 1/R on a sphere)."""
    samples, normals = sample_surface(gt_v, gt_f, CURVATURE_GT_SAMPLES, np.random.default_rng(1))
    tree = cKDTree(samples)
    _, nearest = tree.query(points)
    return np.nan_to_num(mean_curvature(samples, normals, tree, nearest, radius))


def property_bins(by: str, scene: Path, gt_v: np.ndarray, gt_f: np.ndarray, points: np.ndarray, normals: np.ndarray,
                  tolerance: float, pixel: float) -> list[np.ndarray]:
    """One boolean array per bin of `by` over the GT points [n,3] with their GT normals."""
    if by == "views":
        return bin_masks(view_counts(scene, points, tolerance))
    if by == "grazing":
        count = grazing_counts(scene, points, normals, tolerance)
        return [(count >= lo) & (count < hi) for lo, hi in zip(GRAZING_BINS, GRAZING_BINS[1:])]
    h = gt_curvature(gt_v, gt_f, points, CURVATURE_RADIUS_PX * pixel) * pixel
    return [(h >= lo) & (h < hi) for lo, hi in zip(CURVATURE_BINS, CURVATURE_BINS[1:])]


def offsets_per_bin(scene: Path, mesh_path: Path, samples: int, tolerance: float, by: str = "views") -> dict:
    meta = load_transforms(scene)
    gt = o3d.io.read_triangle_mesh(str(scene / meta["sugar2d_synth"]["gt_mesh"]))
    gt_v, gt_f = np.asarray(gt.vertices), np.asarray(gt.triangles)
    mesh = o3d.io.read_triangle_mesh(str(mesh_path))
    v, f = np.asarray(mesh.vertices), np.asarray(mesh.triangles)
    region = ObjectRegion.from_meta(meta)
    if region is not None:
        f = crop_object(v, f, region)
    pixel = pixel_footprint(meta, object_centre(region, gt_v))
    diag = float(np.linalg.norm(gt_v.max(0) - gt_v.min(0)))
    points, _ = sample_surface(v, f, samples, np.random.default_rng(0))
    d, normals, signed = surface_distances(points, gt_v, gt_f)
    near = d < 0.01 * diag
    masks = property_bins(by, scene, gt_v, gt_f, points - signed[:, None] * normals, normals, tolerance, pixel)
    off = signed / pixel
    return {"mesh": str(mesh_path), "by": by, "pixel": pixel, "median_px": float(np.median(off[near])),
            "per_bin_median_px": [float(np.median(off[m & near])) if (m & near).any() else None for m in masks],
            "per_bin_share": [float((m & near).sum() / near.sum()) for m in masks],
            "accuracy": float(d.mean()), "per_bin_accuracy_part": [float(d[m].sum() / len(d)) for m in masks],
            "per_bin_mean_distance": [float(d[m].mean()) if m.any() else None for m in masks],
            "per_bin_height_median": [float(np.median(points[m, 1] - region.ground_y) / diag)
                                      if m.any() and region is not None and region.ground_y is not None else None
                                      for m in masks]}


def plot(rows: list[dict], labels: list[str], out: Path, by: str = "views") -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.6))
    x = np.arange(len(bin_labels(by)))
    for r, label in zip(rows, labels):
        y = [np.nan if v is None else v for v in r["per_bin_median_px"]]
        ax.plot(x, y, marker="o", label=f"{label} (all {r['median_px']:+.2f} px)")
    ax.axhline(0, color="k", lw=0.5)
    ax.set_xticks(x, bin_labels(by))
    ax.set_xlabel(AXIS_LABELS[by])
    ax.set_ylabel("median signed offset (training px)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out, dpi=110)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scene", type=Path, required=True)
    ap.add_argument("meshes", type=Path, nargs="+")
    ap.add_argument("--labels", nargs="+", help="one per mesh, for the plot")
    ap.add_argument("--samples", type=int, default=100000)
    ap.add_argument("--tolerance", type=float, default=0.01, help="depth agreement for 'seen' (scene units)")
    ap.add_argument("--by", choices=sorted(AXIS_LABELS), default="views", help="what the samples are binned by")
    ap.add_argument("--plot", type=Path)
    args = ap.parse_args()
    rows = [offsets_per_bin(args.scene, m, args.samples, args.tolerance, args.by) for m in args.meshes]
    print(json.dumps({"by": args.by, "bins": bin_labels(args.by), "meshes": rows}, indent=1))
    if args.plot:
        plot(rows, args.labels or [m.parent.name for m in args.meshes], args.plot, args.by)


if __name__ == "__main__":
    main()
