"""A copy of a `sugar2d-synth` scene whose aligned priors are its exact GT maps (CPU, no training).

The same photos, SfM points and cameras; `priors/depth` and `priors/normal` hold the GT depth and the
GT normals (camera frame, OpenCV axes, as the priors are stored) wherever the GT has a surface, and
the scene's own aligned prior where it has none (the sky: 0 or its far value, so the sky labels stay
the prior's). Separates what the priors' errors do from what the photos and the training do:

  python benchmarks/exact_prior_scene.py SCENE OUT [--only depth|normal]

`--only` makes one of the two exact and leaves the other the scene's own (realistic) prior.

`images/`, `gt/` and `masks/` are linked, not copied.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
from pathlib import Path

import numpy as np

from sugar2d_method.frames import FLIP_YZ


def camera_normals(normal_world: np.ndarray, c2w_gl: np.ndarray) -> np.ndarray:
    """World-frame normals [H,W,3] to the camera frame with OpenCV axes, for a nerfstudio (OpenGL) c2w."""
    return normal_world @ (c2w_gl @ FLIP_YZ)[:3, :3]  # R_c2w^T n per pixel


def write(scene: Path, out: Path, only: str | None = None) -> int:
    if out.exists():
        raise SystemExit(f"{out}: already exists")
    for need in ("transforms.json", "gt/depth", "gt/normal", "priors/depth", "priors/normal"):
        if not (scene / need).exists():
            raise SystemExit(f"{scene / need}: missing (expected a sugar2d-synth scene with GT maps and aligned priors)")
    tmp = out.with_name(f".{out.name}.tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    try:
        count = _fill(scene, tmp, only)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    tmp.rename(out)
    return count


def _fill(scene: Path, tmp: Path, only: str | None) -> int:
    """Write the copy into `tmp` (`only`: "depth" or "normal" exact, None: both); returns the number of views."""
    meta = json.loads((scene / "transforms.json").read_text())
    (tmp / "priors" / "depth").mkdir(parents=True)
    (tmp / "priors" / "normal").mkdir()
    for name in ("images", "gt", "masks"):
        if (scene / name).exists():
            os.symlink((scene / name).resolve(), tmp / name)
    for name in ("gt_mesh.ply", "sparse_pc.ply", "transforms.json"):
        shutil.copy(scene / name, tmp / name)
    if (scene / "priors" / "manifest.json").exists():
        shutil.copy(scene / "priors" / "manifest.json", tmp / "priors" / "manifest.json")
    for frame in meta["frames"]:
        stem = Path(frame["file_path"]).stem
        depth_gt = np.load(scene / "gt" / "depth" / f"{stem}.npy")
        surface = depth_gt > 0
        depth = np.load(scene / "priors" / "depth" / f"{stem}.npy")
        if only != "normal":
            depth = np.where(surface, depth_gt, depth)
        normal_gt = camera_normals(np.load(scene / "gt" / "normal" / f"{stem}.npy"), np.asarray(frame["transform_matrix"]))
        normal = np.load(scene / "priors" / "normal" / f"{stem}.npy")
        if only != "depth":
            normal = np.where(surface[..., None], normal_gt, normal)
        np.save(tmp / "priors" / "depth" / f"{stem}.npy", depth.astype(np.float32))
        np.save(tmp / "priors" / "normal" / f"{stem}.npy", normal.astype(np.float32))
    return len(meta["frames"])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("scene", type=Path)
    parser.add_argument("out", type=Path)
    parser.add_argument("--only", choices=("depth", "normal"), help="make only this prior exact")
    args = parser.parse_args()
    what = f"the GT {args.only}" if args.only else "the GT maps"
    print(f"wrote {args.out}: {write(args.scene, args.out, args.only)} views with {what} as priors")


if __name__ == "__main__":
    main()
