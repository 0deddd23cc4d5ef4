"""Per-image prior depth scale correction against SfM points, on a synthetic scene.

For every view, the exact GT depth is multiplied by an unknown factor (log-uniform in [1/3, 3])
and by 1 + 2 % Gaussian noise, then `priors.scale_align.fit_depth_scale` recovers the factor from the
scene's sparse points (noisy surface samples plus 2 % outliers, many of them hidden from the view).
Reported: the relative error |fitted scale × factor − 1| over the views, and for comparison the
same error of a plain median of the depth ratios (biased by the points a view does not see).

  python benchmarks/bench_prior_alignment.py --scene demo/bunny
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import open3d as o3d

from sugar2d_method.eval.oracle import frame_camera, load_transforms
from sugar2d_method.priors.scale_align import fit_depth_scale


def plain_median_scale(depth: np.ndarray, K: np.ndarray, w2c: np.ndarray, points: np.ndarray) -> float:
    cam = points @ w2c[:3, :3].T + w2c[:3, 3]
    cam = cam[cam[:, 2] > 1e-6]
    u, v = cam[:, 0] / cam[:, 2] * K[0, 0] + K[0, 2], cam[:, 1] / cam[:, 2] * K[1, 1] + K[1, 2]
    ok = (u >= 0) & (u < depth.shape[1]) & (v >= 0) & (v < depth.shape[0])
    d = depth[v[ok].astype(int), u[ok].astype(int)]
    return float(np.median(cam[ok][d > 0, 2] / d[d > 0]))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", type=Path, default=Path("demo/bunny"))
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    meta = load_transforms(args.scene)
    points = np.asarray(o3d.io.read_point_cloud(str(args.scene / "sparse_pc.ply")).points)
    rng = np.random.default_rng(args.seed)
    errors, median_errors, inlier_frac = [], [], []
    for frame in meta["frames"]:
        K, c2w = frame_camera(meta, frame)
        gt = np.load(args.scene / meta["sugar2d_synth"]["gt_depth_dir"] / f"{Path(frame['file_path']).stem}.npy")
        factor = float(np.exp(rng.uniform(np.log(1 / 3), np.log(3))))
        prior = gt * factor * (1 + 0.02 * rng.standard_normal(gt.shape))
        fit = fit_depth_scale(np.where(gt > 0, prior, 0.0), K, np.linalg.inv(c2w), points)
        errors.append(abs(fit.scale * factor - 1))
        median_errors.append(abs(plain_median_scale(np.where(gt > 0, prior, 0.0), K, np.linalg.inv(c2w), points) * factor - 1))
        inlier_frac.append(fit.inliers / fit.points)
    errors = np.array(errors)
    result = {"views": len(errors), "sparse_points": len(points), "rel_error_mean": float(errors.mean()),
              "rel_error_median": float(np.median(errors)), "rel_error_max": float(errors.max()),
              "inlier_fraction_mean": float(np.mean(inlier_frac)),
              "plain_median_rel_error_mean": float(np.mean(median_errors)),
              "plain_median_rel_error_max": float(np.max(median_errors))}
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
