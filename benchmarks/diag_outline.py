"""Where a trained run's outline lies, and what its background pixels carve in the fusion (CPU, no
training; a sugar2d-synth scene with written masks).

Per training view, in a band of `--band` px around the written mask's edge:
- `missing`: object pixels (mask) whose rendered median depth lies more than `--tol` pixel
  footprints behind the GT depth (the background shows through where the object should be);
- `extra`: background pixels whose rendered depth lies more than `--tol` footprints in front of the
  GT depth (the object, or a floater, covers the background);
- the outline's displacement = (extra − missing) / the edge's length (the mask pixels with a
  4-neighbour outside it), in pixels: negative = the rendered outline lies inside the true one.

Then the same rendered views are fused again with the run's mesh settings (`fuse_and_clean`) and
scored as `sugar2d-eval mesh --scene` does, with the far side of each depth jump left out: a
pixel gets no depth where a pixel within `k` px of it (square window) is nearer by more than the
TSDF's truncation distance. Those are the rays that pass just beside an outline and carve the TSDF
up to the background behind it (Open3D integrates every voxel in front of the observed depth).

`drop` leaves those pixels out; `split` integrates them on their own, after the rest of the view, so
that they update only the TSDF blocks around their own points (Open3D updates every voxel of the
blocks a view's points touch) and carve nothing near the nearer surface. With `--step-ratio R` only
where the drop is R times the rise to the window's farthest pixel: a step, not a surface seen at a
grazing angle, whose depth rises by more than the truncation from pixel to pixel too.

`--sharpen S` fuses the views rendered again with every opacity o made 1 − (1 − o)^S: the median
depth (where the transmittance crosses 0.5) then lies where the trained model's transmittance
crosses 0.5^(1/S), a depth in front of the median (S > 1).

  python benchmarks/diag_outline.py --load-config RUN/config.yml --scene outputs/real/cow \
      [--jump-px 1] [--step-ratio 0 4] [--modes drop split] [--sharpen 1.5 2] [--save-dir DIR] [--json OUT.json]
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
from scipy.ndimage import binary_erosion, maximum_filter, minimum_filter

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sugar2d_method.eval.object_crop import ObjectRegion, compare_in_region, object_centre, pixel_footprint  # noqa: E402
from sugar2d_method.eval.oracle import true_camera  # noqa: E402
from trained_run import load_trained_scene  # noqa: E402


def far_side_of_jumps(depth: np.ndarray, jump: float, k: int, step_ratio: float) -> np.ndarray:
    """Pixels with a valid neighbour (within k px) nearer than their own depth by more than `jump`;
    with `step_ratio` > 0 only where that drop is `step_ratio` times larger than the rise to the
    farthest neighbour, i.e. at a step, not on a surface seen at a grazing angle (a ramp)."""
    size = 2 * k + 1
    nearest = minimum_filter(np.where(depth > 0, depth, np.inf), size=size, mode="nearest")
    farthest = maximum_filter(np.where(depth > 0, depth, -np.inf), size=size, mode="nearest")
    drop = depth - nearest
    far = (depth > 0) & (drop > jump)
    if step_ratio > 0:
        far &= drop > step_ratio * (farthest - depth)
    return far


def outline_counts(rendered: np.ndarray, gt: np.ndarray, mask: np.ndarray, fx: float, tol: float, band: int) -> tuple[int, int, int]:
    """(missing, extra, edge length) of one view; depths in the data's units, 0 = none."""
    edge = mask & ~binary_erosion(mask, iterations=1, border_value=1)
    near_edge = minimum_filter((~edge).astype(np.uint8), size=2 * band + 1) == 0
    footprint = np.where(gt > 0, gt / fx, 0.0)
    valid = near_edge & (gt > 0)
    behind = (rendered <= 0) | (rendered > gt + tol * footprint)
    front = (rendered > 0) & (rendered < gt - tol * footprint)
    return int((valid & mask & behind).sum()), int((valid & ~mask & front).sum()), int(edge.sum())


def render_views(model, cameras, cfg) -> list:
    """The mesh extraction's views of every camera (`mesh.extract.rendered_views`), kept in memory."""
    from sugar2d_method.mesh.extract import rendered_views

    return list(rendered_views(model, cameras, cfg))


def sharpened_views(model, cameras, cfg, power: float) -> list:
    """`render_views` with every opacity o made 1 - (1 - o)^power (restored afterwards)."""
    logits = model.gauss_params["opacities"].data
    kept = logits.clone()
    o = (1 - (1 - torch.sigmoid(kept)) ** power).clamp(1e-6, 1 - 1e-6)
    logits.copy_(torch.log(o / (1 - o)))
    try:
        return render_views(model, cameras, cfg)
    finally:
        logits.copy_(kept)


def main() -> None:
    from sugar2d_method.mesh.extract import fuse_and_clean, opencv_c2ws, tsdf_settings
    from sugar2d_method.mesh.io import mesh_to_original_frame
    from sugar2d_method.mesh.object_select import CaptureGeometry

    ap = argparse.ArgumentParser()
    ap.add_argument("--load-config", type=Path, required=True)
    ap.add_argument("--scene", type=Path, required=True)
    ap.add_argument("--tol", type=float, default=10.0, help="depth tolerance, pixel footprints")
    ap.add_argument("--band", type=int, default=3, help="px around the mask's edge")
    ap.add_argument("--jump-px", type=int, nargs="*", default=[1], help="fuse without the far side of depth jumps within k px")
    ap.add_argument("--step-ratio", type=float, nargs="*", default=[0.0, 4.0], help="0: every drop; R: steps only (drop > R x rise)")
    ap.add_argument("--jump-voxels", type=float, nargs="*", default=[0.0], help="jump threshold: the TSDF truncation plus this many voxels")
    ap.add_argument("--modes", nargs="*", default=["drop", "split"], help="drop: no depth there; split: integrated on their own")
    ap.add_argument("--sharpen", type=float, nargs="*", default=[], help="fuse with the opacities made 1-(1-o)^S")
    ap.add_argument("--save-dir", type=Path, help="write each fused mesh here (the data's frame)")
    ap.add_argument("--json", type=Path)
    a = ap.parse_args()
    meta, synth, frame_of, pipeline, transform, scale = load_trained_scene(a.load_config, a.scene)
    dataset = pipeline.datamanager.train_dataset
    cameras = dataset.cameras.to(pipeline.device)
    cfg = pipeline.model.config.mesh
    settings = tsdf_settings(cameras, cfg)
    pipeline.model.eval()
    views = render_views(pipeline.model, cameras, cfg)
    missing, extra, length = 0, 0, 0
    for (depth, *_), path in zip(views, dataset.image_filenames):
        stem = Path(path).stem
        gt = np.load(a.scene / synth["gt_depth_dir"] / f"{stem}.npy")
        mask = np.asarray(Image.open(a.scene / "masks" / f"{stem}.png")) >= 128
        fx = true_camera(meta, frame_of[stem])[0][0, 0]
        m, e, n = outline_counts(depth / scale, gt, mask, fx, a.tol, a.band)
        missing, extra, length = missing + m, extra + e, length + n
    result = {"outline": {"missing_px": missing / length, "extra_px": extra / length,
                          "displacement_px": (extra - missing) / length, "edge_pixels": length}}
    print(f"outline: missing {missing / length:.3f} px, extra {extra / length:.3f} px, "
          f"displacement {(extra - missing) / length:+.3f} px (edge {length} px over {len(views)} views)")

    region = ObjectRegion.from_meta(meta)
    gt_mesh = o3d.io.read_triangle_mesh(str(a.scene / synth["gt_mesh"]))
    geometry = CaptureGeometry.from_cameras(opencv_c2ws(cameras))
    pixel = pixel_footprint(meta, object_centre(region, np.asarray(gt_mesh.vertices)))
    result["fused"] = {}
    variants = [(0, 0.0, 0.0, "drop", 1.0)] + [(k, r, j, mode, 1.0) for mode in a.modes for k in a.jump_px
                                              for r in a.step_ratio for j in a.jump_voxels]
    variants += [(0, 0.0, 0.0, "sharpen", s) for s in a.sharpen]
    for k, ratio, jv, mode, power in variants:
        jump = settings.sdf_trunc + jv * settings.voxel_size
        if mode == "sharpen":
            name, source, tag = f"opacities 1-(1-o)^{power:g} (median at T {0.5 ** (1 / power):.3f})", sharpened_views(pipeline.model, cameras, cfg, power), f"sharpen{power:g}"
        else:
            name = "as trained" if k == 0 else f"{mode}: far side within {k} px, jump trunc+{jv:g} voxels, step ratio {ratio:g}"
            source, tag = views, f"{mode}{k}_r{ratio:g}_j{jv:g}"
        dropped = []

        def passes():
            for depth, rgb, K, w2c in source:
                far = far_side_of_jumps(depth, jump, k, ratio) if k else np.zeros_like(depth, bool)
                dropped.append(far.sum() / max((depth > 0).sum(), 1))
                yield np.where(far, 0.0, depth), rgb, K, w2c
                if mode == "split" and far.any():  # the far pixels alone: they update only the blocks near their own points
                    yield np.where(far, depth, 0.0), rgb, K, w2c

        mesh = mesh_to_original_frame(fuse_and_clean(passes(), settings, cfg, geometry), transform, scale)
        if a.save_dir:
            a.save_dir.mkdir(parents=True, exist_ok=True)
            o3d.io.write_triangle_mesh(str(a.save_dir / f"{tag}.ply"), mesh)
        metrics, flat = compare_in_region(np.asarray(gt_mesh.vertices), np.asarray(gt_mesh.triangles),
                                          np.asarray(mesh.vertices), np.asarray(mesh.triangles), region)
        d = metrics.as_dict()
        d.update(ground_rms=flat.rms if flat else None, offset_px=metrics.signed_offset_median / pixel,
                 dropped=float(np.mean(dropped)))
        result["fused"][name] = d
        print(f"{name:>42}: dropped {d['dropped'] * 100:.1f}% chamfer {d['chamfer']:.5f} acc {d['accuracy']:.5f} comp {d['completeness']:.5f} "
              f"F@1% {d['fscore_1']:.4f} F@0.5% {d['fscore_0_5']:.4f} offset {d['offset_px']:+.3f} px ground {d['ground_rms']:.4f}", flush=True)
    if a.json:
        a.json.write_text(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
