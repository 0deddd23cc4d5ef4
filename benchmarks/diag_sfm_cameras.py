"""How far `sugar2d-process-data`'s cameras are from the truth, and which of them its checks flag (CPU).

The SfM camera centres are aligned to the true ones (similarity, Umeyama on all cameras, then once
more without the cameras off by more than 5× the median, so one misregistered camera does not
tilt the others), and each camera's error is given in % of the rig size (the largest extent of
the true centres). The
per-camera checks (`sugar2d_method/data/sfm_checks.py`) run on the output's sparse model.

  python benchmarks/diag_sfm_cameras.py --truth SCENE --sfm SFM_SCENE [--bad 1.0]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from sugar2d_method.data.sfm_checks import camera_stats, suspect_cameras
from sugar2d_method.eval.alignment import apply_sim3, umeyama


def centres(scene: Path) -> dict:
    meta = json.loads((scene / "transforms.json").read_text())
    return {Path(f["file_path"]).name: np.asarray(f["transform_matrix"])[:3, 3] for f in meta["frames"]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--truth", type=Path, required=True)
    ap.add_argument("--sfm", type=Path, required=True)
    ap.add_argument("--bad", type=float, default=1.0, help="a camera off by more than this % of the rig is 'bad'")
    args = ap.parse_args()
    import pycolmap

    gt, est = centres(args.truth), centres(args.sfm)
    names = sorted(set(gt) & set(est))
    src, dst = np.array([est[n] for n in names]), np.array([gt[n] for n in names])
    size = float(np.ptp(dst, axis=0).max())
    err = 100 * np.linalg.norm(apply_sim3(*umeyama(src, dst), src) - dst, axis=1) / size
    inliers = err <= 5 * np.median(err)
    err = 100 * np.linalg.norm(apply_sim3(*umeyama(src[inliers], dst[inliers]), src) - dst, axis=1) / size
    flagged = suspect_cameras(camera_stats(pycolmap.Reconstruction(args.sfm / "sparse")))
    bad = {n for n, e in zip(names, err) if e > args.bad}
    out = {"registered": len(names), "of": len(gt), "worst_error_pct": float(err.max()),
           "median_error_pct": float(np.median(err)), "bad": sorted(bad), "flagged": flagged,
           "bad_not_flagged": sorted(bad - set(flagged)), "flagged_not_bad": sorted(set(flagged) - bad),
           "errors_pct": {n: round(float(e), 3) for n, e in zip(names, err)}}
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
