"""Per-image prior depth scale correction against SfM points, on a synthetic scene.

For every view, the exact GT depth is multiplied by an unknown factor (log-uniform in [1/3, 3])
and by 1 + 2 % Gaussian noise, then `priors.scale_align.fit_depth_scale` recovers the factor from the
scene's sparse points (noisy surface samples plus 2 % outliers, many of them hidden from the view).
Reported: the relative error |fitted scale × factor − 1| over the views, and for comparison the
same error of a plain median of the depth ratios (biased by the points a view does not see).
`--kind disparity` does the same for an affine-invariant disparity map (what relative-depth networks
predict): 1/z = a·d + b with a log-uniform in [1/3, 3], b uniform in [0.05, 0.3]·max(1/z) and 2 %
noise on 1/z; `fit_disparity_affine` recovers (a, b), and the error reported is the per-view median
|aligned depth / GT depth − 1| over the object's pixels (and the same for the noiseless map aligned
with the fitted (a, b): the fit's own error).

  python benchmarks/bench_prior_alignment.py --scene demo/bunny [--kind disparity]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import open3d as o3d

from sugar2d_method.eval.oracle import frame_camera, load_transforms
from sugar2d_method.priors.generate import aligned_depth
from sugar2d_method.priors.scale_align import fit_depth_scale, fit_disparity_affine


def plain_median_scale(depth: np.ndarray, K: np.ndarray, w2c: np.ndarray, points: np.ndarray) -> float:
    cam = points @ w2c[:3, :3].T + w2c[:3, 3]
    cam = cam[cam[:, 2] > 1e-6]
    u, v = cam[:, 0] / cam[:, 2] * K[0, 0] + K[0, 2], cam[:, 1] / cam[:, 2] * K[1, 1] + K[1, 2]
    ok = (u >= 0) & (u < depth.shape[1]) & (v >= 0) & (v < depth.shape[0])
    d = depth[v[ok].astype(int), u[ok].astype(int)]
    return float(np.median(cam[ok][d > 0, 2] / d[d > 0]))


def views(scene: Path):
    """(K, w2c, GT depth) of every view of a synthetic scene, and its sparse points."""
    meta = load_transforms(scene)
    points = np.asarray(o3d.io.read_point_cloud(str(scene / "sparse_pc.ply")).points)
    out = []
    for frame in meta["frames"]:
        K, c2w = frame_camera(meta, frame)
        gt = np.load(scene / meta["sugar2d_synth"]["gt_depth_dir"] / f"{Path(frame['file_path']).stem}.npy")
        out.append((K, np.linalg.inv(c2w), gt))
    return out, points


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", type=Path, default=Path("demo/bunny"))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--kind", choices=["scale", "disparity"], default="scale")
    args = ap.parse_args()
    cams, points = views(args.scene)
    rng = np.random.default_rng(args.seed)
    result = (disparity if args.kind == "disparity" else scale)(cams, points, rng)
    print(json.dumps({"kind": args.kind, "views": len(cams), "sparse_points": len(points), **result}, indent=2))


def scale(cams, points, rng) -> dict:
    errors, median_errors, inlier_frac = [], [], []
    for K, w2c, gt in cams:
        factor = float(np.exp(rng.uniform(np.log(1 / 3), np.log(3))))
        prior = np.where(gt > 0, gt * factor * (1 + 0.02 * rng.standard_normal(gt.shape)), 0.0)
        fit = fit_depth_scale(prior, K, w2c, points)
        errors.append(abs(fit.scale * factor - 1))
        median_errors.append(abs(plain_median_scale(prior, K, w2c, points) * factor - 1))
        inlier_frac.append(fit.inliers / fit.points)
    errors = np.array(errors)
    return {"rel_error_mean": float(errors.mean()), "rel_error_median": float(np.median(errors)),
            "rel_error_max": float(errors.max()), "inlier_fraction_mean": float(np.mean(inlier_frac)),
            "plain_median_rel_error_mean": float(np.mean(median_errors)),
            "plain_median_rel_error_max": float(np.max(median_errors))}


def disparity(cams, points, rng) -> dict:
    errors, fit_errors, inlier_frac = [], [], []
    for K, w2c, gt in cams:
        inv = np.where(gt > 0, 1 / np.maximum(gt, 1e-9), 0.0)
        a = float(np.exp(rng.uniform(np.log(1 / 3), np.log(3))))
        b = float(rng.uniform(0.05, 0.3)) * inv.max()
        disp = np.where(gt > 0, (inv * (1 + 0.02 * rng.standard_normal(gt.shape)) - b) / a, 0.0)
        fit = fit_disparity_affine(disp, K, w2c, points)
        depth = aligned_depth("disparity", disp, fit.scale, fit.shift, np.inf)
        obj = (gt > 0) & (depth > 0)
        errors.append(float(np.median(np.abs(depth[obj] / gt[obj] - 1))))
        clean = aligned_depth("disparity", np.where(gt > 0, (inv - b) / a, 0.0), fit.scale, fit.shift, np.inf)
        fit_errors.append(float(np.median(np.abs(clean[obj] / gt[obj] - 1))))  # the fit alone, without the noise
        inlier_frac.append(fit.inliers / fit.points)
    return {"depth_rel_error_median_mean": float(np.mean(errors)), "depth_rel_error_median_max": float(np.max(errors)),
            "fit_rel_error_median_mean": float(np.mean(fit_errors)), "fit_rel_error_median_max": float(np.max(fit_errors)),
            "inlier_fraction_mean": float(np.mean(inlier_frac))}


if __name__ == "__main__":
    main()
