"""Where the spread of a stage-1 mesh comes from: each view's rendered depth against the GT depth
and against the fused mesh, on the object, for a trained run on a sugar2d-synth scene (CPU, no
training).

Per training view, on the object's pixels (the scene's written masks, eroded by 2 px so the
silhouette is left out; rendered alpha >= 0.5), in pixel footprints at the pixel's depth
(z / fx):
- rendered - GT: what each view's median depth says (its median = the view's offset, its robust
  std = the view's spread);
- mesh - GT: the fused stage-1 mesh ray-cast into the view (the 3D error after fusion);
- rendered - mesh: the part of a view's depth the fusion did not keep (view-specific).
If the spread of rendered - GT is mostly view-specific, the TSDF's average over views should cancel
it; what survives in mesh - GT is error every view agrees on (the surfels' own shape).

The silhouette: on the pixels beside the mask's edge where the GT depth jumps by more than
JUMP (relative) to the other side (the ground contact and self-occlusion steps below it are left
out), a mask pixel whose rendered depth is not within JUMP/2 of its GT depth is eroded, an outside
pixel with a GT surface (not the sky, which a run without a learned sky draws with surfels) whose
rendered depth is nearer than its GT by JUMP/2 is dilated; (eroded - dilated) over the
edge's pixel count is the silhouette's inward shift in pixels (the mask is the object at pixel
centres, so an unbiased render scores 0; the edge's pixel count is about 1.2x its length, so a disk
rendered 1 px smaller reads 0.86 px).

`--fuse` then fuses the same rendered views again with a multi-view consistency filter (a pixel is
kept when its point, projected into the NEIGHBOURS nearest views, lands within TOL_PX
footprints of their rendered depth in at least MIN_AGREE of them; `--filters TOL_PX:MIN_AGREE:NEIGHBOURS[:checked] ...`; `checked` keeps the pixels no neighbour sees within 10 TOL_PX) and scores both meshes as
`sugar2d-eval mesh --scene` does; `--components N ...` and `--keep-seen` fuse the same views again
with other clean-ups (`mesh/cleanup.py`).

  python benchmarks/diag_depth_spread.py --load-config RUN/config.yml --scene outputs/real/cow \
      --mesh RUN/stage1_mesh.ply [--fuse] [--json OUT.json]
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import open3d as o3d
import torch
from PIL import Image
from scipy.ndimage import binary_erosion, maximum_filter, minimum_filter

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sugar2d_method.eval.object_crop import ObjectRegion, compare_in_region, object_centre, pixel_footprint  # noqa: E402
from sugar2d_method.eval.oracle import true_camera  # noqa: E402
from sugar2d_method.frames import pixel_rays  # noqa: E402
from trained_run import load_trained_scene  # noqa: E402


def robust(x: np.ndarray) -> dict:
    med = float(np.median(x))
    return {"median": med, "rstd": float(1.4826 * np.median(np.abs(x - med))), "rms": float(np.sqrt((x ** 2).mean())),
            "p90_abs": float(np.percentile(np.abs(x), 90))}


def silhouette_shift(depth: np.ndarray, gt: np.ndarray, mask: np.ndarray, jump: float = 0.2) -> tuple[float, int]:
    """(inward shift in px, edge pixel count) of a rendered depth map's object silhouette against the
    pixel-centre `mask`, where the GT depth jumps by more than `jump` across the edge (sky = far)."""
    far = np.where(gt > 0, gt, np.inf)
    obj_near = minimum_filter(np.where(mask, far, np.inf), size=3)  # the object's depth beside an outside pixel
    bg_far = maximum_filter(np.where(mask, 0.0, far), size=3)  # the background's depth beside a mask pixel
    inner = mask & (bg_far > far * (1 + jump))
    outer = ~mask & (gt > 0) & (far > obj_near * (1 + jump))  # not the sky: surfels drawing it would count
    rendered = np.where(depth > 0, depth, np.inf)
    with np.errstate(invalid="ignore"):  # inf - inf where a mask pixel renders nothing: not within reach
        eroded = inner & ~(np.abs(rendered - far) <= 0.5 * jump * far)
    dilated = outer & (rendered < far * (1 - 0.5 * jump))
    edge = int(inner.sum())
    return (float(eroded.sum()) - float(dilated.sum())) / max(edge, 1), edge


def raycast_depth(scene: o3d.t.geometry.RaycastingScene, K: np.ndarray, c2w: np.ndarray, h: int, w: int) -> np.ndarray:
    """z-depth of the mesh per pixel (inf where the ray misses)."""
    rays = o3d.core.Tensor(pixel_rays(K, c2w, h, w).reshape(-1, 6))
    return scene.cast_rays(rays)["t_hit"].numpy().reshape(h, w).astype(np.float64)


def consistency_filter(depths: list[np.ndarray], Ks: list[np.ndarray], c2ws: list[np.ndarray], neighbours: int,
                       tol_px: float, min_agree: int, checked_only: bool = False) -> list[np.ndarray]:
    """Zero the pixels of each view whose point no `min_agree` of its nearest views confirm
    (`checked_only`: only those that some neighbour sees within 10 `tol_px` of it, i.e. the same
    surface at an inconsistent depth; a pixel no neighbour can check stays)."""
    centres = np.stack([c[:3, 3] for c in c2ws])
    out = []
    for i, (d, K, c2w) in enumerate(zip(depths, Ks, c2ws)):
        h, w = d.shape
        valid = d > 0
        ys, xs = np.nonzero(valid)
        z = d[ys, xs]
        cam = np.stack([(xs + 0.5 - K[0, 2]) / K[0, 0] * z, (ys + 0.5 - K[1, 2]) / K[1, 1] * z, z], -1)
        world = cam @ c2w[:3, :3].T + c2w[:3, 3]
        order = np.argsort(np.linalg.norm(centres - centres[i], axis=1))[1 : neighbours + 1]
        agree = np.zeros(len(z), dtype=np.int32)
        checked = np.zeros(len(z), dtype=bool)
        for j in order:
            w2c = np.linalg.inv(c2ws[j])
            pj = world @ w2c[:3, :3].T + w2c[:3, 3]
            zj = pj[:, 2]
            u = Ks[j][0, 0] * pj[:, 0] / np.maximum(zj, 1e-9) + Ks[j][0, 2]
            v = Ks[j][1, 1] * pj[:, 1] / np.maximum(zj, 1e-9) + Ks[j][1, 2]
            inside = (zj > 0) & (u >= 0) & (u < depths[j].shape[1]) & (v >= 0) & (v < depths[j].shape[0])
            dj = np.zeros(len(z))
            dj[inside] = depths[j][v[inside].astype(int), u[inside].astype(int)]
            foot = zj / Ks[j][0, 0]
            agree += (inside & (dj > 0) & (np.abs(dj - zj) <= tol_px * foot)).astype(np.int32)
            checked |= inside & (dj > 0) & (np.abs(dj - zj) <= 10 * tol_px * foot)
        keep = np.zeros_like(valid)
        keep[ys, xs] = (agree >= min_agree) | (checked_only & ~checked)
        out.append(np.where(keep, d, 0.0))
    return out


@torch.no_grad()
def main() -> None:
    from sugar2d_method.mesh.extract import fuse_and_clean, opencv_c2ws, rendered_views, tsdf_settings
    from sugar2d_method.mesh.io import mesh_to_original_frame
    from sugar2d_method.mesh.object_select import CaptureGeometry

    ap = argparse.ArgumentParser()
    ap.add_argument("--load-config", type=Path, required=True)
    ap.add_argument("--scene", type=Path, required=True)
    ap.add_argument("--mesh", type=Path, required=True)
    ap.add_argument("--fuse", action="store_true")
    ap.add_argument("--filters", nargs="*", default=["1:3:8"],
                    help="consistency filters TOL_PX:MIN_AGREE:NEIGHBOURS[:checked], each fused and scored with --fuse")
    ap.add_argument("--components", type=int, nargs="+", help="keep this many largest components (default: the run's); each is fused and scored")
    ap.add_argument("--keep-seen", action="store_true", help="also fuse and score each variant with the keep-seen clean-up")
    ap.add_argument("--save", type=Path, help="write each fused mesh here (data frame)")
    ap.add_argument("--json", type=Path)
    a = ap.parse_args()
    meta, synth, frame_of, pipeline, transform, scale = load_trained_scene(a.load_config, a.scene)
    dataset = pipeline.datamanager.train_dataset
    mesh = o3d.io.read_triangle_mesh(str(a.mesh))
    rc = o3d.t.geometry.RaycastingScene()
    rc.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
    cameras = dataset.cameras.to(pipeline.device)
    cfg = pipeline.model.config.mesh
    views = list(rendered_views(pipeline.model, cameras, cfg))  # nerfstudio frame, as the run fused them
    pooled = {"render_gt": [], "mesh_gt": [], "render_mesh": []}
    rows = []
    for idx, path in enumerate(dataset.image_filenames):
        stem = Path(path).stem
        K, c2w = true_camera(meta, frame_of[stem])
        gt = np.load(a.scene / synth["gt_depth_dir"] / f"{stem}.npy")
        full_mask = np.asarray(Image.open(a.scene / "masks" / f"{stem}.png")) >= 128
        mask = binary_erosion(full_mask, iterations=2)
        depth = views[idx][0] / scale
        shift, edge = silhouette_shift(depth, gt, full_mask)
        h, w = gt.shape
        zm = raycast_depth(rc, K, c2w, h, w)
        sel = mask & (gt > 0) & (depth > 0) & np.isfinite(zm)
        foot = gt[sel] / K[0, 0]
        e = {"render_gt": (depth[sel] - gt[sel]) / foot, "mesh_gt": (zm[sel] - gt[sel]) / foot,
             "render_mesh": (depth[sel] - zm[sel]) / foot}
        row = {"view": stem, "pixels": int(sel.sum()), "silhouette_shift_px": shift, "silhouette_edge_px": edge}
        for k, v in e.items():
            pooled[k].append(v)
            row[k] = robust(v)
        rows.append(row)
    summary = {k: robust(np.concatenate(v)) for k, v in pooled.items()}
    summary["view_offsets_rstd"] = float(np.std([r["render_gt"]["median"] for r in rows]))
    summary["within_view_rstd_median"] = float(np.median([r["render_gt"]["rstd"] for r in rows]))
    edges = np.array([r["silhouette_edge_px"] for r in rows], dtype=float)
    summary["silhouette_shift_px"] = float(np.dot(edges, [r["silhouette_shift_px"] for r in rows]) / max(edges.sum(), 1))
    print(f"{'object pixels, px footprints':>30} {'median':>8} {'rstd':>8} {'rms':>8} {'p90|e|':>8}")
    for k in pooled:
        s = summary[k]
        print(f"{k:>30} {s['median']:>8.3f} {s['rstd']:>8.3f} {s['rms']:>8.3f} {s['p90_abs']:>8.3f}")
    print(f"views' own offsets: std {summary['view_offsets_rstd']:.3f} px; within-view rstd, median over views "
          f"{summary['within_view_rstd_median']:.3f} px")
    print(f"silhouette: {summary['silhouette_shift_px']:+.3f} px inward (edge-weighted over views; negative = dilated)")
    result = {"summary": summary, "views": rows}
    if a.fuse:
        region = ObjectRegion.from_meta(meta)
        gt_mesh = o3d.io.read_triangle_mesh(str(a.scene / synth["gt_mesh"]))
        settings = tsdf_settings(cameras, cfg)
        c2ws_cv = opencv_c2ws(cameras)
        geometry = CaptureGeometry.from_cameras(c2ws_cv)
        Ks = [v[2] for v in views]
        c2ws = [np.linalg.inv(v[3]) for v in views]
        pixel = pixel_footprint(meta, object_centre(region, np.asarray(gt_mesh.vertices)))
        fused = {}
        variants = [("as trained", None)] + [(f"consistency {f}", f) for f in a.filters]
        variants = [(f"{name}, {c} components" if a.components else name, spec, replace(cfg, components=c, keep_seen=False))
                    for name, spec in variants for c in (a.components or [cfg.components])]
        if a.keep_seen:
            variants += [(f"{name}, keep-seen", spec, replace(c, keep_seen=True)) for name, spec, c in variants]
        for name, spec, fuse_cfg in variants:
            depths = [v[0] for v in views]
            if spec is not None:
                tol, agree, near, *mode = spec.split(":")
                depths = consistency_filter(depths, Ks, c2ws, int(near), float(tol), int(agree), mode == ["checked"])
            kept = sum(int((d > 0).sum()) for d in depths) / max(1, sum(int((v[0] > 0).sum()) for v in views))
            m = fuse_and_clean(iter([(d, v[1], v[2], v[3]) for d, v in zip(depths, views)]), settings, fuse_cfg, geometry)
            m = mesh_to_original_frame(m, transform, scale)
            if a.save:
                a.save.mkdir(parents=True, exist_ok=True)
                o3d.io.write_triangle_mesh(str(a.save / (name.replace(" ", "_").replace(":", "-").replace(",", "") + ".ply")), m)
            metrics, flat = compare_in_region(np.asarray(gt_mesh.vertices), np.asarray(gt_mesh.triangles),
                                              np.asarray(m.vertices), np.asarray(m.triangles), region)
            d = metrics.as_dict()
            d.update(pixels_kept=kept, ground_rms=flat.rms if flat else None,
                     offset_px=metrics.signed_offset_median / pixel)
            fused[name] = d
            print(f"{name:>20}: kept {kept:.3f} chamfer {d['chamfer']:.5f} acc {d['accuracy']:.5f} comp "
                  f"{d['completeness']:.5f} F@1% {d['fscore_1']:.4f} F@0.5% {d['fscore_0_5']:.4f} offset {d['offset_px']:+.3f} px "
                  f"ground {d['ground_rms']:.4f}")
        result["fused"] = fused
    if a.json:
        a.json.write_text(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
