"""The object selection (`--extraction.select.*`) applied to a finished run's mesh of a
sugar2d-synth scene with a ground: faces kept and the object-crop figures per setting (CPU).

  python benchmarks/diag_object_select.py --scene outputs/real/bunny --mesh RUN/stage1_mesh.ply [--settings NAME ...]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import open3d as o3d

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sugar2d_method.eval.object_crop import ObjectRegion, compare_in_region  # noqa: E402
from sugar2d_method.eval.oracle import frame_camera, load_transforms  # noqa: E402
from sugar2d_method.mesh.object_select import CaptureGeometry, ObjectSelectConfig, select_object  # noqa: E402

SETTINGS = {
    "none": ObjectSelectConfig(),
    "radius 1.0": ObjectSelectConfig(radius=1.0),
    "radius 0.6": ObjectSelectConfig(radius=0.6),
    "radius 1.0 + ground": ObjectSelectConfig(radius=1.0, remove_ground=True),
    "radius 0.6 + ground": ObjectSelectConfig(radius=0.6, remove_ground=True),
    "radius 1.0 + ground, 300k faces": ObjectSelectConfig(radius=1.0, remove_ground=True, target_faces=300000),
}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scene", type=Path, required=True)
    ap.add_argument("--mesh", type=Path, required=True)  # in the data's frame (what the method writes)
    ap.add_argument("--samples", type=int, default=200000)
    ap.add_argument("--settings", nargs="+", choices=list(SETTINGS), default=list(SETTINGS))
    a = ap.parse_args()
    meta = load_transforms(a.scene)
    c2ws = np.stack([frame_camera(meta, f)[1] for f in meta["frames"]])
    geometry = CaptureGeometry.from_cameras(c2ws)
    region = ObjectRegion.from_meta(meta)
    gt = o3d.io.read_triangle_mesh(str(a.scene / "gt_mesh.ply"))
    mesh = o3d.io.read_triangle_mesh(str(a.mesh))
    rows = {}
    for name in a.settings:
        cfg = SETTINGS[name]
        out = select_object(mesh, cfg, geometry, lambda v: v)
        m, flat = compare_in_region(np.asarray(gt.vertices), np.asarray(gt.triangles), np.asarray(out.vertices),
                                    np.asarray(out.triangles), region, samples=a.samples)
        rows[name] = {"faces": len(out.triangles), "chamfer": m.chamfer, "accuracy": m.accuracy,
                      "completeness": m.completeness, "fscore_1": m.fscore_1,
                      "fscore_0_5": m.fscore_0_5, "ground_faces_left": None if flat is None else flat.samples}
        print(f"{name:34s} faces {len(out.triangles):>9d}  Chamfer {m.chamfer:.5f}  accuracy {m.accuracy:.5f}  "
              f"completeness {m.completeness:.5f}  F@1% {m.fscore_1:.4f}  "
              f"F@0.5% {m.fscore_0_5:.4f}", flush=True)
    print(json.dumps({"scene": str(a.scene), "mesh": str(a.mesh), "rows": rows}))


if __name__ == "__main__":
    main()
