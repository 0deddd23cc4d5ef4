"""What removing a uniform offset would give: a mesh moved along its vertex normals, scored (CPU).

A what-if with the GT, not a method: the mesh's vertices are moved outwards along their normals by
each of `--offsets` (scene units; by default its own median signed offset, the value that makes it
zero), and every moved mesh is scored as `sugar2d-eval mesh --scene SCENE` scores it (object crop on
scenes with a ground, ground flatness, signed offset). One JSON line per offset.

  python benchmarks/diag_offset_whatif.py --scene outputs/real/cow MESH.ply [--offsets 0.001 0.002]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import open3d as o3d

from sugar2d_method.eval.object_crop import ObjectRegion, compare_in_region
from sugar2d_method.eval.oracle import load_transforms


def scores(scene: Path, mesh: o3d.geometry.TriangleMesh, offsets: list, samples: int) -> list:
    meta = load_transforms(scene)
    gt = o3d.io.read_triangle_mesh(str(scene / meta["sugar2d_synth"]["gt_mesh"]))
    gt_v, gt_f = np.asarray(gt.vertices), np.asarray(gt.triangles)
    region = ObjectRegion.from_meta(meta)
    mesh.compute_vertex_normals()
    v, f, n = np.asarray(mesh.vertices), np.asarray(mesh.triangles), np.asarray(mesh.vertex_normals)
    if not offsets:  # its own median signed offset, as sugar2d-eval mesh measures it
        m, _ = compare_in_region(gt_v, gt_f, v, f, region, samples=samples, seed=0)
        offsets = [-m.signed_offset_median]
    rows = []
    for off in offsets:
        m, flat = compare_in_region(gt_v, gt_f, v + off * n, f, region, samples=samples, seed=0)
        rows.append({"offset": off, **m.as_dict(), **(flat.as_dict() if flat is not None else {})})
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", type=Path, required=True)
    ap.add_argument("mesh", type=Path)
    ap.add_argument("--offsets", type=float, nargs="*", default=[], help="outward moves (scene units); none = its own median offset")
    ap.add_argument("--samples", type=int, default=200000)
    args = ap.parse_args()
    mesh = o3d.io.read_triangle_mesh(str(args.mesh))
    for row in scores(args.scene, mesh, args.offsets, args.samples):
        print(json.dumps({"mesh": str(args.mesh), **row}))


if __name__ == "__main__":
    main()
