"""The signed offset of meshes per visibility bin on a sugar2d-synth scene (CPU).

The predicted mesh's samples within 1% of the diagonal of the GT surface (as `sugar2d-eval mesh`,
cropped to the object on scenes with a ground), binned by how many training views see their
closest GT point (exact GT depth maps, `diag_completeness.view_counts`); per bin the median signed
distance to the GT surface in training pixels at the object (negative = inside) and the share
of the samples. Also over all the samples (floaters included): each bin's part of the accuracy
(its distances summed over the sample count, so the parts add up to the accuracy), its mean
distance and, on a scene with a ground, its samples' median height above it (/ the diagonal). Optionally a plot of all meshes.

  python benchmarks/diag_offset_bins.py --scene SCENE [--labels A B] [--plot OUT.png] MESH.ply [MESH.ply ...]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import open3d as o3d

from diag_completeness import BIN_LABELS, bin_masks, view_counts
from sugar2d_method.eval.mesh_metrics import sample_surface, surface_distances
from sugar2d_method.eval.object_crop import ObjectRegion, crop_object, object_centre, pixel_footprint
from sugar2d_method.eval.oracle import load_transforms


def offsets_per_bin(scene: Path, mesh_path: Path, samples: int, tolerance: float) -> dict:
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
    masks = bin_masks(view_counts(scene, points - signed[:, None] * normals, tolerance))
    off = signed / pixel
    return {"mesh": str(mesh_path), "pixel": pixel, "median_px": float(np.median(off[near])),
            "per_bin_median_px": [float(np.median(off[m & near])) if (m & near).any() else None for m in masks],
            "per_bin_share": [float((m & near).sum() / near.sum()) for m in masks],
            "accuracy": float(d.mean()), "per_bin_accuracy_part": [float(d[m].sum() / len(d)) for m in masks],
            "per_bin_mean_distance": [float(d[m].mean()) if m.any() else None for m in masks],
            "per_bin_height_median": [float(np.median(points[m, 1] - region.ground_y) / diag)
                                      if m.any() and region is not None and region.ground_y is not None else None
                                      for m in masks]}


def plot(rows: list[dict], labels: list[str], out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.6))
    x = np.arange(len(BIN_LABELS))
    for r, label in zip(rows, labels):
        y = [np.nan if v is None else v for v in r["per_bin_median_px"]]
        ax.plot(x, y, marker="o", label=f"{label} (all {r['median_px']:+.2f} px)")
    ax.axhline(0, color="k", lw=0.5)
    ax.set_xticks(x, BIN_LABELS)
    ax.set_xlabel("training views that see the GT point")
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
    ap.add_argument("--plot", type=Path)
    args = ap.parse_args()
    rows = [offsets_per_bin(args.scene, m, args.samples, args.tolerance) for m in args.meshes]
    print(json.dumps({"bins": BIN_LABELS, "meshes": rows}, indent=1))
    if args.plot:
        plot(rows, args.labels or [m.parent.name for m in args.meshes], args.plot)


if __name__ == "__main__":
    main()
