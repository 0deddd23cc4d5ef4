"""Where a stage-1 run's surface sits relative to the GT surface of a sugar2d-synth scene (CPU).

Four measurements behind the "erosion" and DBSCAN notes in RESULTS.md:
1. signed distance (Open3D, negative = inside the GT mesh) of the run's surfel centres near the
   surface, median and opacity-weighted mean, in the scene's units;
2. the run's mesh scored as is and pushed outwards along its vertex normals by `--offsets`
   (a what-if: how much of the Chamfer a uniform inward offset explains);
3. silhouette dilation of surfels placed exactly on the GT surface (GT normals, opacity 0.9):
   rendered alpha area over mask area, and pixels with alpha >= 0.5 outside the mask / mask pixels
   with alpha < 0.5, per scale and per low-pass filter (`--lowpass`);
4. DBSCAN pruning (supplementary §2) applied to the run's final surfels, on the raw centres and on
   the centres merged per voxel of the median surfel size: surfels outside the largest cluster, and
   how many of those (merged rule) lie on the GT surface.

  python benchmarks/diag_surface_offset.py --run RUN --mesh MESH.ply --scene outputs/bench_stage1/bunny
  python benchmarks/diag_surface_offset.py --vertices MESH.ply [MESH.ply ...] --scene SCENE   # vertices only
  python benchmarks/diag_surface_offset.py --silhouettes --scene SCENE                     # item 3 only
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import open3d as o3d
import torch
from PIL import Image

from rasterizer_cuda.api import rasterize_surfels
from sugar2d_method.eval.mesh_metrics import compare_meshes, sample_surface
from sugar2d_method.eval.oracle import frame_camera, load_transforms
from sugar2d_method.frames import to_original_frame
from sugar2d_method.stage1.init import quats_from_normals
from sugar2d_method.stage1.pruning import clone_merge_voxel, dbscan_keep_mask


def _surfels(run: Path) -> dict:
    ckpt = sorted((run / "nerfstudio_models").glob("*.ckpt"))[-1]
    state = torch.load(ckpt, map_location="cpu", weights_only=False)["pipeline"]
    return {k.split(".")[-1]: v for k, v in state.items() if "gauss_params" in k}


def _scene_frame(run: Path, means: np.ndarray) -> np.ndarray:
    """Surfel centres from nerfstudio's frame back to the scene's (GT) frame."""
    tr = json.loads((run / "dataparser_transforms.json").read_text())
    return to_original_frame(means, np.asarray(tr["transform"]), float(tr["scale"]))


def surfel_offsets(run: Path, g: dict, scene_sdf: o3d.t.geometry.RaycastingScene) -> dict:
    means = _scene_frame(run, g["means"].numpy())
    opacity = torch.sigmoid(g["opacities"][:, 0]).numpy()
    sdf = scene_sdf.compute_signed_distance(o3d.core.Tensor(means.astype(np.float32))).numpy()
    near = np.abs(sdf) < 0.1
    return {"surfels": int(len(sdf)), "near_surface": int(near.sum()), "sdf_median": float(np.median(sdf[near])),
            "sdf_opacity_weighted_mean": float(np.average(sdf[near], weights=opacity[near]))}


def vertex_offsets(paths: list, scene_sdf: o3d.t.geometry.RaycastingScene) -> dict:
    """Median signed distance of each mesh's vertices within 0.05 of the GT surface."""
    out = {}
    for path in paths:
        v = np.asarray(o3d.io.read_triangle_mesh(str(path)).vertices, dtype=np.float32)
        sdf = scene_sdf.compute_signed_distance(o3d.core.Tensor(v)).numpy()
        out[str(path)] = float(np.median(sdf[np.abs(sdf) < 0.05]))
    return out


def dbscan_removals(run: Path, g: dict, scene_sdf: o3d.t.geometry.RaycastingScene) -> dict:
    """Surfels DBSCAN would remove from the run's final surfels, and the share of those (merged
    rule) lying within 0.01 / 0.03 of the GT surface (real surface, not floaters)."""
    means = g["means"].numpy()
    voxel = clone_merge_voxel(g["scales"])
    raw, eps_raw = dbscan_keep_mask(means)
    merged, eps_merged = dbscan_keep_mask(means, voxel=voxel)
    removed = _scene_frame(run, means[~merged])
    sdf = np.abs(scene_sdf.compute_signed_distance(o3d.core.Tensor(removed.astype(np.float32))).numpy())
    return {"surfels": int(len(means)), "raw_removed": int((~raw).sum()), "raw_eps": eps_raw, "voxel": voxel,
            "merged_removed": int((~merged).sum()), "merged_eps": eps_merged,
            "merged_removed_within_0.01_of_gt": float((sdf < 0.01).mean()) if len(sdf) else 0.0,
            "merged_removed_within_0.03_of_gt": float((sdf < 0.03).mean()) if len(sdf) else 0.0}


def offset_mesh_scores(mesh_path: Path, gt: o3d.geometry.TriangleMesh, offsets: list) -> list:
    mesh = o3d.io.read_triangle_mesh(str(mesh_path))
    mesh.compute_vertex_normals()
    v, f, n = np.asarray(mesh.vertices), np.asarray(mesh.triangles), np.asarray(mesh.vertex_normals)
    rows = []
    for off in offsets:
        m = compare_meshes(np.asarray(gt.vertices), np.asarray(gt.triangles), v + off * n, f)
        rows.append({"offset": off, "accuracy": m.accuracy, "completeness": m.completeness, "chamfer": m.chamfer,
                     "f1": m.fscore_1, "f0_5": m.fscore_0_5})
    return rows


def gt_surfel_dilation(scene: Path, gt: o3d.geometry.TriangleMesh, scales: list, count: int, views: int,
                       lowpass_modes: list) -> list:
    v, f = np.asarray(gt.vertices), np.asarray(gt.triangles)
    pts, normals = sample_surface(v, f, count, np.random.default_rng(0))
    quats = torch.as_tensor(quats_from_normals(normals), dtype=torch.float32)
    meta = load_transforms(scene)
    rows = []
    for lowpass, scale in [(m, s) for m in lowpass_modes for s in scales]:
        ratios, extra, missing = [], [], []
        for frame in meta["frames"][:views]:
            K, c2w = frame_camera(meta, frame)[:2]
            mask = np.asarray(Image.open(scene / frame["mask_path"])) > 0
            with torch.no_grad():
                out = rasterize_surfels(torch.as_tensor(pts, dtype=torch.float32), quats, torch.full((count, 2), scale),
                                        torch.full((count,), 0.9), torch.ones(count, 3),
                                        torch.as_tensor(np.linalg.inv(c2w), dtype=torch.float32),
                                        torch.as_tensor(K, dtype=torch.float32), mask.shape[1], mask.shape[0],
                                        lowpass=lowpass)
            alpha = out.alpha[..., 0].numpy()
            ratios.append(alpha.sum() / mask.sum())
            extra.append(int(((alpha >= 0.5) & ~mask).sum()))
            missing.append(int(((alpha < 0.5) & mask).sum()))
        rows.append({"lowpass": lowpass, "scale": scale, "alpha_area_over_mask": float(np.mean(ratios)),
                     "pixels_outside_mask": float(np.mean(extra)), "mask_pixels_uncovered": float(np.mean(missing)),
                     "mask_pixels": int(mask.sum())})
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", type=Path, help="stage-1 run folder (config.yml, nerfstudio_models/)")
    ap.add_argument("--mesh", type=Path, help="the run's exported mesh (scene frame)")
    ap.add_argument("--vertices", type=Path, nargs="+", help="only: vertex signed distances of these meshes")
    ap.add_argument("--scene", type=Path, required=True)
    ap.add_argument("--offsets", type=float, nargs="+", default=[0.0, 0.006, 0.012])
    ap.add_argument("--scales", type=float, nargs="+", default=[0.005, 0.01, 0.02])
    ap.add_argument("--surfels", type=int, default=50000)
    ap.add_argument("--views", type=int, default=6)
    ap.add_argument("--lowpass", nargs="+", default=["2dgs", "coverage"], help="surfel filters for item 3")
    ap.add_argument("--silhouettes", action="store_true", help="only item 3 (no run needed)")
    args = ap.parse_args()
    meta = load_transforms(args.scene)
    gt_path = args.scene / meta["sugar2d_synth"]["gt_mesh"]
    gt = o3d.io.read_triangle_mesh(str(gt_path))
    sdf_scene = o3d.t.geometry.RaycastingScene()
    sdf_scene.add_triangles(o3d.t.io.read_triangle_mesh(str(gt_path)))
    if args.vertices:
        print(json.dumps({"vertex_sdf_median": vertex_offsets(args.vertices, sdf_scene)}, indent=1))
        return
    dilation = lambda: gt_surfel_dilation(args.scene, gt, args.scales, args.surfels, args.views, args.lowpass)  # noqa: E731
    if args.silhouettes:
        print(json.dumps({"gt_surfel_dilation": dilation()}, indent=1))
        return
    if args.run is None or args.mesh is None:
        ap.error("--run and --mesh are required (or --vertices)")
    surfels = _surfels(args.run)  # the checkpoint, read once
    result = {"surfels": surfel_offsets(args.run, surfels, sdf_scene),
              "offset_mesh": offset_mesh_scores(args.mesh, gt, args.offsets),
              "gt_surfel_dilation": dilation(),
              "dbscan": dbscan_removals(args.run, surfels, sdf_scene)}
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
