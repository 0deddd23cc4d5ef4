"""Where a mesh's accuracy error comes from on a sugar2d-synth scene: the predicted surface on the
object crop that lies far from the GT, and the largest blobs of it (CPU).

  python benchmarks/diag_floaters.py --scene outputs/real/bunny MESH.ply [MESH.ply ...]

Samples the predicted mesh's faces in the object crop (`sugar2d-eval mesh --scene`'s) by area and
reports the share farther than 2% and 5% of the GT's diagonal from the GT surface, the mean
distance with and without the > 5% ones, and the `--blobs` largest DBSCAN clusters (eps 1.25% of
the diagonal) of the > 2% samples: their share of the samples, centre (scene frame) and median
distance. One JSON line per mesh.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from sklearn.cluster import DBSCAN

from sugar2d_method.cli.eval import read_mesh
from sugar2d_method.eval.mesh_metrics import distance_to_surface, sample_surface
from sugar2d_method.eval.object_crop import ObjectRegion, crop_object
from sugar2d_method.eval.oracle import load_transforms


def floaters(scene: Path, mesh: Path, samples: int, blobs: int) -> dict:
    meta = load_transforms(scene)
    region = ObjectRegion.from_meta(meta)
    if region is None:
        raise ValueError(f"--scene: {scene} has no ground region (not a sugar2d-synth pathtrace scene)")
    gt_v, gt_f = read_mesh(scene / meta["sugar2d_synth"]["gt_mesh"], "scene")
    pr_v, pr_f = read_mesh(mesh, "mesh")
    points, _ = sample_surface(pr_v, crop_object(pr_v, pr_f, region), samples, np.random.default_rng(0))
    d, _ = distance_to_surface(points, gt_v, gt_f)
    diag = float(np.linalg.norm(gt_v.max(0) - gt_v.min(0)))
    far = d > 0.02 * diag
    out = {"mesh": str(mesh), "far_2pct": float(far.mean()), "far_5pct": float((d > 0.05 * diag).mean()),
           "mean": float(d.mean()), "mean_within_5pct": float(d[d <= 0.05 * diag].mean()), "blobs": []}
    if far.sum() >= 10:
        label = DBSCAN(eps=0.0125 * diag, min_samples=10).fit_predict(points[far])
        sizes = sorted(((int((label == k).sum()), k) for k in set(label.tolist()) if k >= 0), reverse=True)
        for size, k in sizes[:blobs]:
            sel = label == k
            out["blobs"].append({"share": size / samples, "centre": points[far][sel].mean(0).round(3).tolist(),
                                 "median_distance": float(np.median(d[far][sel]))})
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", type=Path, required=True)
    ap.add_argument("meshes", type=Path, nargs="+")
    ap.add_argument("--samples", type=int, default=200000)
    ap.add_argument("--blobs", type=int, default=3)
    args = ap.parse_args()
    for mesh in args.meshes:
        print(json.dumps(floaters(args.scene, mesh, args.samples, args.blobs)), flush=True)


if __name__ == "__main__":
    main()
