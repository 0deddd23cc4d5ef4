"""A copy of a `sugar2d-synth` scene whose aligned priors are its exact GT maps (CPU, no training).

The same photos, SfM points and cameras; `priors/depth` and `priors/normal` hold the GT depth and the
GT normals (camera frame, OpenCV axes, as the priors are stored) wherever the GT has a surface, and
the scene's own aligned prior where it has none (the sky: 0 or its far value, so the sky labels stay
the prior's). Separates what the priors' errors do from what the photos and the training do:

  python benchmarks/exact_prior_scene.py SCENE OUT [--only depth|normal]

`--only` makes one of the two exact and leaves the other the scene's own (realistic) prior.
`--normal-error blur|distortion|noise` (with `--only normal`) gives the GT normals one of the
realistic prior's three errors (`synth.priors.Realism`'s values, the other two off), to tell which
of them costs the reconstruction:

  python benchmarks/exact_prior_scene.py SCENE OUT --only normal --normal-error blur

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
from sugar2d_method.synth.priors import Realism, realistic_view

NORMAL_ERRORS = ("blur", "distortion", "noise")


def one_error(error: str) -> Realism:
    """`Realism` with only the normal prior's `error` left on (its default size)."""
    full = Realism()
    return Realism(normal_distortion=full.normal_distortion if error == "distortion" else 0.0,
                   edge_blur_px=full.edge_blur_px if error == "blur" else 0.0,
                   normal_noise=full.normal_noise if error == "noise" else 0.0)


def camera_normals(normal_world: np.ndarray, c2w_gl: np.ndarray) -> np.ndarray:
    """World-frame normals [H,W,3] to the camera frame with OpenCV axes, for a nerfstudio (OpenGL) c2w."""
    return normal_world @ (c2w_gl @ FLIP_YZ)[:3, :3]  # R_c2w^T n per pixel


def write(scene: Path, out: Path, only: str | None = None, normal_error: str | None = None, seed: int = 0) -> int:
    if normal_error is not None and only != "normal":
        raise SystemExit(f"--normal-error {normal_error}: needs --only normal (the depth stays the scene's prior)")
    if normal_error is not None and normal_error not in NORMAL_ERRORS:
        raise SystemExit(f"--normal-error {normal_error}: expected one of {', '.join(NORMAL_ERRORS)}")
    if out.exists():
        raise SystemExit(f"{out}: already exists")
    for need in ("transforms.json", "gt/depth", "gt/normal", "priors/depth", "priors/normal"):
        if not (scene / need).exists():
            raise SystemExit(f"{scene / need}: missing (expected a sugar2d-synth scene with GT maps and aligned priors)")
    tmp = out.with_name(f".{out.name}.tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    try:
        count = _fill(scene, tmp, only, normal_error, seed)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    tmp.rename(out)
    return count


def _fill(scene: Path, tmp: Path, only: str | None, normal_error: str | None, seed: int) -> int:
    """Write the copy into `tmp` (`only`: "depth" or "normal" exact, None: both; `normal_error`: one
    realistic error on the GT normals); returns the number of views."""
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
    realism = one_error(normal_error) if normal_error else None
    for index, frame in enumerate(meta["frames"]):
        stem = Path(frame["file_path"]).stem
        depth_gt = np.load(scene / "gt" / "depth" / f"{stem}.npy")
        surface = depth_gt > 0
        depth = np.load(scene / "priors" / "depth" / f"{stem}.npy")
        if only != "normal":
            depth = np.where(surface, depth_gt, depth)
        normal_gt = camera_normals(np.load(scene / "gt" / "normal" / f"{stem}.npy"), np.asarray(frame["transform_matrix"]))
        if realism is not None:
            normal_gt = realistic_view(depth_gt, normal_gt, np.random.default_rng([seed, index]), realism)[1]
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
    parser.add_argument("--normal-error", choices=NORMAL_ERRORS,
                        help="with --only normal: the GT normals carry this one of the realistic errors")
    parser.add_argument("--seed", type=int, default=0, help="the --normal-error noise's seed")
    args = parser.parse_args()
    what = f"the GT {args.only}" if args.only else "the GT maps"
    what += f" with the realistic {args.normal_error}" if args.normal_error else ""
    print(f"wrote {args.out}: {write(args.scene, args.out, args.only, args.normal_error, args.seed)} views with {what} as priors")


if __name__ == "__main__":
    main()
