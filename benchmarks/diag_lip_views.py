"""Which views see the raised parts of a mesh's ground, and how far inside their images (CPU; a
sugar2d-synth scene with a ground).

Takes the mesh's vertices on the flatness ring (`eval/object_crop.py`) more than `--rise` above the
ground (within the figure's slab) and, for comparison, those within 0.005 of it. For each, over the
scene's true cameras: how many views see it (in front of the camera, inside the image, not behind
the true surface there by more than 5%), and the largest distance from the image's edge, in pixels,
at which any view has it.

  python benchmarks/diag_lip_views.py --mesh RUN/stage1_mesh.ply --scene outputs/real/cow [--rise 0.02]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import open3d as o3d

from diag_init_samples import scene_views
from sugar2d_method.eval.object_crop import RING, SLAB, ObjectRegion


def view_counts(points: np.ndarray, scene: Path) -> tuple[np.ndarray, np.ndarray]:
    """(views that see each point, the largest edge distance in px over the views that have it inside)."""
    views, gts, _ = scene_views(scene)
    seen, deepest = np.zeros(len(points), dtype=np.int64), np.zeros(len(points))
    for view, gt in zip(views, gts):
        w2c = np.linalg.inv(view.c2w)
        cam = points @ w2c[:3, :3].T + w2c[:3, 3]
        z = cam[:, 2]
        pix = cam @ view.K.T
        u, v = pix[:, 0] / np.maximum(pix[:, 2], 1e-9), pix[:, 1] / np.maximum(pix[:, 2], 1e-9)
        h, w = gt.shape
        inside = (z > 0) & (u >= 0) & (u < w) & (v >= 0) & (v < h)
        true = np.zeros(len(points))
        true[inside] = gt[v[inside].astype(np.int64), u[inside].astype(np.int64)]
        seen += inside & ((true <= 0) | (z < 1.05 * true))
        edge = np.minimum(np.minimum(u, w - u), np.minimum(v, h - v))
        deepest = np.maximum(deepest, np.where(inside, edge, 0.0))
    return seen, deepest


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mesh", type=Path, required=True)
    ap.add_argument("--scene", type=Path, required=True)
    ap.add_argument("--rise", type=float, default=0.02, help="a vertex this far above the ground is raised")
    a = ap.parse_args()
    region = ObjectRegion.from_meta(json.loads((a.scene / "transforms.json").read_text()))
    if region is None or region.ground_y is None:
        raise SystemExit(f"{a.scene}: transforms.json has no ground or object box (expected a sugar2d-synth scene with a ground)")
    vertices = np.asarray(o3d.io.read_triangle_mesh(str(a.mesh)).vertices)
    centre = (region.box_min + region.box_max) / 2
    half = 0.5 * np.linalg.norm((region.box_max - region.box_min)[[0, 2]])
    radius = np.linalg.norm((vertices - centre)[:, [0, 2]], axis=1) / half
    height = vertices[:, 1] - region.ground_y
    ring = (radius >= RING[0]) & (radius <= RING[1])
    for name, sel in ((f"raised > {a.rise}", ring & (height > a.rise) & (height <= SLAB * region.diagonal)),
                      ("flat, within 0.005", ring & (np.abs(height) < 0.005))):
        if not sel.any():
            print(f"{name}: no vertices")
            continue
        seen, deepest = view_counts(vertices[sel], a.scene)
        print(f"{name}: {sel.sum()} vertices; views that see them: median {np.median(seen):.0f}, 10th pct "
              f"{np.percentile(seen, 10):.0f}; deepest inside any image: median {np.median(deepest):.1f} px, 90th pct "
              f"{np.percentile(deepest, 90):.1f} px, within 16 px of the edge in every view: {np.mean(deepest < 16) * 100:.0f}%")


if __name__ == "__main__":
    main()
