"""How far stage 1's prior-depth samples start from the truth on a sugar2d-synth scene (CPU).

Draws the paper's centre-weighted samples (1000 per view, `stage1/init.py`) from the `priors/` of all
the scene's views, in the scene's own frame, and applies each `init-depth-correction` to them, then compares
each sample's depth with the GT depth of its pixel (`gt/depth`): the median of d / d_GT - 1 (signed, > 0 = too
deep) and the same in pixel footprints (`px_median`, along the ray; `px_mean_trimmed` the mean within
`TRIM_PX`), the median and 90th percentile of
|d / d_GT - 1|, the share more than 5% too deep (behind the surface seen there) and too shallow,
and the samples dropped and moved; the same on the object alone where the scene has masks, on its
interior, on its edge band (`EDGE_BAND_PX` of the mask's edge) and off it (the ground). Needs the
scene's images, priors, SfM points and GT maps.

  python benchmarks/diag_init_samples.py --scene outputs/real/cow [--corrections none sfm-local multiview photometric]
      [--ncc-thresholds 0.5 0.7 0.9] [--skip-depth-edges] [--sweep-surface plane|chord|auto] [--drop-unconfirmed]
      [--sweep-fill prior|neighbours]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import open3d as o3d
from PIL import Image
from scipy.ndimage import binary_erosion

from sugar2d_method.data.datamanager import PriorView
from sugar2d_method.frames import FLIP_YZ
from sugar2d_method.stage1 import init

TRIM_PX = 3.0  # px_mean_trimmed: the mean of the errors within this many pixel footprints (the tail left out)
EDGE_BAND_PX = 5  # object_edge: the object's samples within this many pixels of its mask's edge


def scene_views(scene: Path) -> tuple[list[PriorView], list[np.ndarray], list[np.ndarray]]:
    """The scene's views with their priors (OpenCV cameras in the scene frame), GT depths and object
    masks (from `masks/`, all False where the scene has none; not used for sampling)."""
    meta = json.loads((scene / "transforms.json").read_text())
    views, gts, masks = [], [], []
    for frame in meta["frames"]:
        stem = Path(frame["file_path"]).stem
        K = np.array([[frame.get("fl_x", meta.get("fl_x")), 0, frame.get("cx", meta.get("cx"))],
                      [0, frame.get("fl_y", meta.get("fl_y")), frame.get("cy", meta.get("cy"))], [0, 0, 1.0]])
        image = np.asarray(Image.open(scene / frame["file_path"]).convert("RGB"), dtype=np.float32) / 255
        views.append(PriorView(K=K, c2w=np.asarray(frame["transform_matrix"]) @ FLIP_YZ, image=image,
                               depth=np.load(scene / "priors" / "depth" / f"{stem}.npy"),
                               normal=np.load(scene / "priors" / "normal" / f"{stem}.npy"), mask=None))
        gts.append(np.load(scene / "gt" / "depth" / f"{stem}.npy"))
        mask = scene / "masks" / f"{stem}.png"
        masks.append(np.asarray(Image.open(mask).convert("L")) > 127 if mask.exists() else np.zeros(image.shape[:2], bool))
    return views, gts, masks


def _stats(e: np.ndarray, fx: np.ndarray) -> dict:
    ok = np.isfinite(e)
    px = e[ok] * fx[ok]
    near = np.abs(px) < TRIM_PX
    return {"px_median": float(np.median(px)), "px_mean_trimmed": float(px[near].mean()) if near.any() else float("nan"), "rel_median": float(np.median(e[ok])), "abs_rel_median": float(np.median(np.abs(e[ok]))), "abs_rel_p90": float(np.percentile(np.abs(e[ok]), 90)),
            "deeper_than_5pct": float((e[ok] > 0.05).mean()), "shallower_than_5pct": float((e[ok] < -0.05).mean())}


def _relative_error(view: PriorView, gt_depth: np.ndarray, rows: np.ndarray, cols: np.ndarray,
                    factor: np.ndarray) -> np.ndarray:
    """d / d_GT - 1 of the samples at (rows, cols) with their depth scaled by `factor`; NaN on GT sky."""
    gt = gt_depth[rows, cols]
    return np.where(gt > 0, view.depth[rows, cols] * factor / np.maximum(gt, 1e-12) - 1, np.nan)


def _drawable(view: PriorView, skip_depth_edges: bool) -> np.ndarray:
    """The pixels stage 1 draws its samples from (`prior_init`'s, without masks)."""
    return (view.depth > 0) & ~init.depth_edges(view.depth) if skip_depth_edges else view.depth > 0


def sample_errors(views: list[PriorView], gts: list[np.ndarray], masks: list[np.ndarray], sfm: np.ndarray,
                  correction: str, per_image: int, skip_depth_edges: bool, surface: str,
                  drop_unconfirmed: bool, fill: str = "prior") -> dict:
    rng = np.random.default_rng(0)
    errors, on_object, interior, fxs, drawn, kept, moved = [], [], [], [], 0, 0, 0
    start = time.time()
    for i, view in enumerate(views):
        h, w = view.depth.shape
        rows, cols = init.sample_centre_pixels(w, h, per_image, _drawable(view, skip_depth_edges), rng)
        if correction == "multiview":
            factor = init.multiview_correction(views, i, init.backproject(view, rows, cols)[0])
        elif correction == "photometric":
            factor = init.photometric_correction(views, i, rows, cols, surface, drop_unconfirmed, fill=fill)
        elif correction == "sfm-local":
            factor = init.local_correction(view, sfm, rows, cols)
        else:
            factor = np.ones(len(rows))
        keep = np.isfinite(factor)
        drawn, kept, moved = drawn + len(rows), kept + int(keep.sum()), moved + int((factor[keep] != 1).sum())
        errors.append(_relative_error(view, gts[i], rows[keep], cols[keep], factor[keep]))
        on_object.append(masks[i][rows[keep], cols[keep]])
        interior.append(binary_erosion(masks[i], iterations=EDGE_BAND_PX)[rows[keep], cols[keep]])
        fxs.append(np.full(int(keep.sum()), view.K[0, 0]))
    e, obj, inner, fx = (np.concatenate(a) for a in (errors, on_object, interior, fxs))
    out = {"correction": correction, "sweep_surface": surface, "sweep_fill": fill, "drop_unconfirmed": drop_unconfirmed, "skip_depth_edges": skip_depth_edges, "samples": drawn, "dropped": drawn - kept, "moved": moved,
           "on_gt_sky": int((~np.isfinite(e)).sum()), **_stats(e, fx)}
    if obj.any():
        out["object"] = {"samples": int(obj.sum()), **_stats(e[obj], fx[obj])}
        for name, part in (("object_interior", inner), ("object_edge", obj & ~inner), ("off_object", ~obj)):
            if part.any():
                out[name] = {"samples": int(part.sum()), **_stats(e[part], fx[part])}
    return {**out, "seconds": round(time.time() - start, 1)}


def photometric_sweep(views: list[PriorView], gts: list[np.ndarray], masks: list[np.ndarray], per_image: int,
                      thresholds: list[float], skip_depth_edges: bool, surface: str) -> list[dict]:
    """The photometric correction at each NCC threshold (one plane sweep, the same samples as above):
    the samples' errors, and among the samples it moves the share that it moves the wrong way
    (|error| grows by more than 2% of the depth: a false match)."""
    rng = np.random.default_rng(0)
    before, best, score, on_object, fxs = [], [], [], [], []
    for i, view in enumerate(views):
        h, w = view.depth.shape
        rows, cols = init.sample_centre_pixels(w, h, per_image, _drawable(view, skip_depth_edges), rng)
        factor, ncc = init.photometric_search(views, i, rows, cols, surface)
        before.append(_relative_error(view, gts[i], rows, cols, np.ones(len(rows))))
        best.append(_relative_error(view, gts[i], rows, cols, factor))
        score.append(ncc)
        on_object.append(masks[i][rows, cols])
        fxs.append(np.full(len(rows), view.K[0, 0]))
    e0, e1, ncc, obj, fx = (np.concatenate(a) for a in (before, best, score, on_object, fxs))
    rows = []
    for t in thresholds:
        move = ncc >= t
        e = np.where(move, e1, e0)
        wrong = move & np.isfinite(e0) & (np.abs(e1) > np.abs(e0) + 0.02)
        row = {"correction": "photometric", "sweep_surface": surface, "skip_depth_edges": skip_depth_edges, "min_ncc": t, "moved": int(move.sum()), "moved_wrong": int(wrong.sum()), **_stats(e, fx)}
        if obj.any():
            row["object"] = {"moved": int((move & obj).sum()), "moved_wrong": int((wrong & obj).sum()), **_stats(e[obj], fx[obj])}
        rows.append(row)
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", type=Path, required=True)
    ap.add_argument("--corrections", nargs="*", default=["none", "sfm-local", "multiview", "photometric"])
    ap.add_argument("--per-image", type=int, default=1000)
    ap.add_argument("--ncc-thresholds", type=float, nargs="*", default=[],
                    help="also sweep the photometric correction's PH_MIN_NCC over these")
    ap.add_argument("--skip-depth-edges", action="store_true", help="draw as init-skip-depth-edges does")
    ap.add_argument("--sweep-surface", choices=["plane", "chord", "auto"], default="plane",
                    help="the photometric correction's patch surface, as init-sweep-surface")
    ap.add_argument("--drop-unconfirmed", action="store_true", help="as init-drop-unconfirmed does")
    ap.add_argument("--sweep-fill", choices=["prior", "neighbours"], default="prior", help="as init-sweep-fill does")
    args = ap.parse_args()
    views, gts, masks = scene_views(args.scene)
    sfm = np.asarray(o3d.io.read_point_cloud(str(args.scene / "sparse_pc.ply")).points)
    for correction in args.corrections:
        print(json.dumps(sample_errors(views, gts, masks, sfm, correction, args.per_image, args.skip_depth_edges,
                                        args.sweep_surface, args.drop_unconfirmed, args.sweep_fill)), flush=True)
    if args.ncc_thresholds:
        for row in photometric_sweep(views, gts, masks, args.per_image, args.ncc_thresholds, args.skip_depth_edges,
                                      args.sweep_surface):
            print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
