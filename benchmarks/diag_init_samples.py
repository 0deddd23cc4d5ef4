"""How far stage 1's prior-depth samples start from the truth on a sugar2d-synth scene (CPU).

Draws the paper's centre-weighted samples (1000 per view, `stage1/init.py`) from the `priors/` of all
the scene's views, in the scene's own frame, and applies each `init-depth-correction` to them, then compares
each sample's depth with the GT depth of its pixel (`gt/depth`): the median and 90th percentile of
|d / d_GT - 1|, the share more than 5% too deep (behind the surface seen there) and too shallow,
and the samples dropped and moved. Needs the scene's images, priors, SfM points and GT maps.

  python benchmarks/diag_init_samples.py --scene outputs/real/cow [--corrections none sfm-local multiview photometric]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import open3d as o3d
from PIL import Image

from sugar2d_method.data.datamanager import PriorView
from sugar2d_method.frames import FLIP_YZ
from sugar2d_method.stage1 import init


def scene_views(scene: Path) -> tuple[list[PriorView], list[np.ndarray]]:
    """The scene's views with their priors (OpenCV cameras in the scene frame) and GT depths."""
    meta = json.loads((scene / "transforms.json").read_text())
    views, gts = [], []
    for frame in meta["frames"]:
        stem = Path(frame["file_path"]).stem
        K = np.array([[frame.get("fl_x", meta.get("fl_x")), 0, frame.get("cx", meta.get("cx"))],
                      [0, frame.get("fl_y", meta.get("fl_y")), frame.get("cy", meta.get("cy"))], [0, 0, 1.0]])
        image = np.asarray(Image.open(scene / frame["file_path"]).convert("RGB"), dtype=np.float32) / 255
        views.append(PriorView(K=K, c2w=np.asarray(frame["transform_matrix"]) @ FLIP_YZ, image=image,
                               depth=np.load(scene / "priors" / "depth" / f"{stem}.npy"),
                               normal=np.load(scene / "priors" / "normal" / f"{stem}.npy"), mask=None))
        gts.append(np.load(scene / "gt" / "depth" / f"{stem}.npy"))
    return views, gts


def sample_errors(views: list[PriorView], gts: list[np.ndarray], sfm: np.ndarray, correction: str, per_image: int) -> dict:
    rng = np.random.default_rng(0)
    errors, drawn, kept, moved = [], 0, 0, 0
    start = time.time()
    for i, view in enumerate(views):
        h, w = view.depth.shape
        rows, cols = init.sample_centre_pixels(w, h, per_image, view.depth > 0, rng)
        if correction == "multiview":
            factor = init.multiview_correction(views, i, init.backproject(view, rows, cols)[0])
        elif correction == "photometric":
            factor = init.photometric_correction(views, i, rows, cols)
        elif correction == "sfm-local":
            factor = init.local_correction(view, sfm, rows, cols)
        else:
            factor = np.ones(len(rows))
        keep = np.isfinite(factor)
        drawn, kept, moved = drawn + len(rows), kept + int(keep.sum()), moved + int((factor[keep] != 1).sum())
        gt = gts[i][rows[keep], cols[keep]]
        depth = view.depth[rows[keep], cols[keep]] * factor[keep]
        errors.append(np.where(gt > 0, depth / np.maximum(gt, 1e-12) - 1, np.nan))
    e = np.concatenate(errors)
    ok = np.isfinite(e)
    return {"correction": correction, "samples": drawn, "dropped": drawn - kept, "moved": moved, "on_gt_sky": int((~ok).sum()),
            "abs_rel_median": float(np.median(np.abs(e[ok]))), "abs_rel_p90": float(np.percentile(np.abs(e[ok]), 90)),
            "deeper_than_5pct": float((e[ok] > 0.05).mean()), "shallower_than_5pct": float((e[ok] < -0.05).mean()),
            "seconds": round(time.time() - start, 1)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", type=Path, required=True)
    ap.add_argument("--corrections", nargs="+", default=["none", "sfm-local", "multiview", "photometric"])
    ap.add_argument("--per-image", type=int, default=1000)
    args = ap.parse_args()
    views, gts = scene_views(args.scene)
    sfm = np.asarray(o3d.io.read_point_cloud(str(args.scene / "sparse_pc.ply")).points)
    for correction in args.corrections:
        print(json.dumps(sample_errors(views, gts, sfm, correction, args.per_image)), flush=True)


if __name__ == "__main__":
    main()
