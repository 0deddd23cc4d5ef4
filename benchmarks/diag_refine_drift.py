"""Does stage 2 move a perfect mesh? Refinement started from the GT mesh of a sugar2d-synth scene,
and the signed distance of its refined vertices to the GT surface per visibility bin (CPU).

The GT mesh is midpoint-subdivided `--subdivide` times (the surface is unchanged, the triangles get
closer to the size stage 2 sees on a TSDF mesh), written in the data's original frame and refined
with `ns-train sugar2d-refine --pipeline.model.mesh GT` for `--iterations` steps. An unbiased
refinement leaves the vertices on the surface; a negative median means the photometric loss pulls
the surface inward (against the outward normal).

  python benchmarks/diag_refine_drift.py --scene outputs/bench_stage1/bunny --out OUT \
      [--iterations 600] [--subdivide 1] [--extra-args "--pipeline.model.background-mode fixed"]
"""

from __future__ import annotations

import argparse
import json
import subprocess
from pathlib import Path

import numpy as np
import open3d as o3d

from diag_completeness import BIN_LABELS, bin_masks, view_counts
from sugar2d_method.eval.oracle import load_transforms


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", type=Path, required=True)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--iterations", type=int, default=600)
    ap.add_argument("--subdivide", type=int, default=1)
    ap.add_argument("--res-scale", type=float, default=1.0)
    ap.add_argument("--tolerance", type=float, default=0.02, help="depth agreement for 'seen' (scene units)")
    ap.add_argument("--extra-args", default="", help="more ns-train flags, one string")
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    meta = load_transforms(args.scene)
    gt = o3d.io.read_triangle_mesh(str(args.scene / meta["sugar2d_synth"]["gt_mesh"]))
    start = gt.subdivide_midpoint(args.subdivide) if args.subdivide > 0 else gt
    start_path = args.out / "gt_start.ply"
    o3d.io.write_triangle_mesh(str(start_path), start)
    cmd = ["ns-train", "sugar2d-refine", "--data", str(args.scene), "--output-dir", str(args.out), "--timestamp", "run",
           "--vis", "tensorboard", "--max-num-iterations", str(args.iterations), "--steps-per-eval-image",
           str(10 * args.iterations), "--steps-per-save", str(args.iterations),
           "--pipeline.datamanager.camera-res-scale-factor", str(args.res_scale), "--pipeline.model.mesh", str(start_path),
           *args.extra_args.split()]
    with open(args.out / "refine.log", "w") as log:
        subprocess.run(cmd, check=True, stdout=log, stderr=subprocess.STDOUT)
    refined = o3d.io.read_triangle_mesh(str(args.out / args.scene.name / "sugar2d-refine" / "run" / "refined_mesh.ply"))
    surface = o3d.t.geometry.RaycastingScene()
    surface.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(gt))
    v0, v1 = np.asarray(start.vertices), np.asarray(refined.vertices)
    if len(v0) != len(v1):
        raise ValueError(f"refined mesh has {len(v1)} vertices, the start {len(v0)}: cannot pair them")
    sd = surface.compute_signed_distance(o3d.core.Tensor(v1.astype(np.float32))).numpy()
    masks = bin_masks(view_counts(args.scene, v0, args.tolerance))
    result = {"iterations": args.iterations, "vertices": len(v0), "triangles": len(start.triangles),
              "extra_args": args.extra_args, "signed_distance_median": float(np.median(sd)),
              "abs_distance_mean": float(np.abs(sd).mean()), "bins": BIN_LABELS,
              "share_of_vertices": [float(m.mean()) for m in masks],
              "signed_distance_median_per_bin": [float(np.median(sd[m])) if m.any() else None for m in masks]}
    (args.out / "drift.json").write_text(json.dumps(result, indent=1))
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
