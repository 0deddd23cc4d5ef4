"""Does a trained stage-1 run's depth depend on the viewing angle, and does fusing the frontal views
more heavily help? (CPU, no training; a sugar2d-synth scene with written masks.)

Per training view, on the object's pixels (the written masks eroded by 1 px, rendered depth > 0),
the rendered median depth minus the GT depth along the ray, in pixel footprints at the pixel's
depth (positive = behind the GT surface), binned by |cos| of the angle between the rendered normal
and the pixel's ray (0 = grazing, 1 = frontal).

Then the same rendered views are fused again with the run's mesh settings (`fuse_and_clean`) and
scored as `sugar2d-eval mesh --scene` does:
- `cos>=C`: the pixels whose |cos| is below C dropped;
- `tiered A/B/...`: each view integrated once whole and once more per threshold with only the
  pixels at or above it (Open3D's TSDF takes no per-pixel weight, so the frontal pixels count
  1 + the number of thresholds they pass).

  python benchmarks/diag_view_angle.py --load-config RUN/config.yml --scene outputs/real/cow \
      [--drop 0.15 0.3 0.45 0.6] [--tiers 0.5/0.75 0.4/0.6/0.8] [--json OUT.json]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import open3d as o3d
import torch
from PIL import Image
from scipy.ndimage import binary_erosion

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sugar2d_method.eval.object_crop import ObjectRegion, compare_in_region, object_centre, pixel_footprint  # noqa: E402
from sugar2d_method.eval.oracle import true_camera  # noqa: E402
from sugar2d_method.frames import pixel_rays  # noqa: E402
from trained_run import load_trained_scene  # noqa: E402

COS_BINS = np.array([0.0, 0.1, 0.2, 0.3, 0.5, 0.7, 1.0 + 1e-6])


def main() -> None:
    from sugar2d_method.mesh.extract import camera_matrices, fuse_and_clean, opencv_c2ws, tsdf_settings
    from sugar2d_method.mesh.io import mesh_to_original_frame
    from sugar2d_method.mesh.object_select import CaptureGeometry

    ap = argparse.ArgumentParser()
    ap.add_argument("--load-config", type=Path, required=True)
    ap.add_argument("--scene", type=Path, required=True)
    ap.add_argument("--drop", type=float, nargs="*", default=[0.15, 0.3, 0.45, 0.6], help="fuse without the pixels below each |cos|")
    ap.add_argument("--tiers", nargs="*", default=["0.5/0.75", "0.4/0.6/0.8"], help="fuse with the pixels above each threshold counted again")
    ap.add_argument("--json", type=Path)
    a = ap.parse_args()
    meta, synth, frame_of, pipeline, transform, scale = load_trained_scene(a.load_config, a.scene)
    dataset = pipeline.datamanager.train_dataset
    cameras = dataset.cameras.to(pipeline.device)
    cfg = pipeline.model.config.mesh
    views, errors = [], [[] for _ in COS_BINS[:-1]]
    for idx, path in enumerate(dataset.image_filenames):
        with torch.no_grad():
            out = pipeline.model.get_outputs_for_camera(cameras[idx : idx + 1])
        depth = out["depth"][..., 0].float().cpu().numpy().copy()
        depth[(out["accumulation"][..., 0].cpu().numpy() < cfg.alpha_threshold) | ~np.isfinite(depth)] = 0.0
        normal = out["normal"].cpu().numpy() * 2 - 1  # the display image of the world normals, [0,1] -> [-1,1]
        normal /= np.maximum(np.linalg.norm(normal, axis=-1, keepdims=True), 1e-8)
        K, w2c = camera_matrices(cameras, idx)
        h, w = depth.shape
        rays = pixel_rays(K, np.linalg.inv(w2c), h, w)[..., 3:]
        cos = np.abs((normal * rays).sum(-1)) / np.linalg.norm(rays, axis=-1)
        rgb = (out["rgb"].clamp(0, 1).cpu().numpy() * 255).round().astype(np.uint8)
        views.append((depth, cos, rgb, K, w2c))
        stem = Path(path).stem
        gt = np.load(a.scene / synth["gt_depth_dir"] / f"{stem}.npy")
        mask = binary_erosion(np.asarray(Image.open(a.scene / "masks" / f"{stem}.png")) >= 128, iterations=1)
        fx = true_camera(meta, frame_of[stem])[0][0, 0]
        sel = mask & (gt > 0) & (depth > 0)
        err, c = (depth[sel] / scale - gt[sel]) / (gt[sel] / fx), cos[sel]
        for k in range(len(COS_BINS) - 1):
            errors[k].append(err[(c >= COS_BINS[k]) & (c < COS_BINS[k + 1])])
    pooled = [np.concatenate(e) for e in errors]
    total = sum(len(e) for e in pooled)
    result = {"bins": []}
    print(f"{'|cos|':>10} {'share':>7} {'rendered - GT, median px':>26}")
    for k, e in enumerate(pooled):
        row = {"cos": [float(COS_BINS[k]), float(min(COS_BINS[k + 1], 1.0))], "share": len(e) / max(total, 1),
               "median_px": float(np.median(e)) if len(e) else None}
        result["bins"].append(row)
        print(f"{row['cos'][0]:.1f}-{row['cos'][1]:.1f} {row['share'] * 100:6.1f}% {row['median_px'] if len(e) else float('nan'):+26.3f}")

    region = ObjectRegion.from_meta(meta)
    gt_mesh = o3d.io.read_triangle_mesh(str(a.scene / synth["gt_mesh"]))
    settings = tsdf_settings(cameras, cfg)
    geometry = CaptureGeometry.from_cameras(opencv_c2ws(cameras))
    pixel = pixel_footprint(meta, object_centre(region, np.asarray(gt_mesh.vertices)))
    variants = [("as trained", [0.0])] + [(f"cos>={c}", [c]) for c in a.drop]
    variants += [(f"tiered {t}", [0.0] + [float(x) for x in t.split("/")]) for t in a.tiers]
    result["fused"] = {}
    for name, thresholds in variants:
        def passes():
            for depth, cos, rgb, K, w2c in views:
                for c in thresholds:
                    yield np.where(cos >= c, depth, 0.0), rgb, K, w2c

        mesh = mesh_to_original_frame(fuse_and_clean(passes(), settings, cfg, geometry), transform, scale)
        metrics, flat = compare_in_region(np.asarray(gt_mesh.vertices), np.asarray(gt_mesh.triangles),
                                          np.asarray(mesh.vertices), np.asarray(mesh.triangles), region)
        d = metrics.as_dict()
        d.update(ground_rms=flat.rms if flat else None, offset_px=metrics.signed_offset_median / pixel)
        result["fused"][name] = d
        print(f"{name:>20}: chamfer {d['chamfer']:.5f} acc {d['accuracy']:.5f} comp {d['completeness']:.5f} "
              f"F@1% {d['fscore_1']:.4f} F@0.5% {d['fscore_0_5']:.4f} offset {d['offset_px']:+.3f} px ground {d['ground_rms']:.4f}")
    if a.json:
        a.json.write_text(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
