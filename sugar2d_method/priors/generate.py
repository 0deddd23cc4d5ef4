"""Write a scene's prior folders with Metric3D (`sugar2d-priors`, or `ns-train sugar2d` on demand).

Per image, as the model trains on it: Metric3D depth and normals
(`metric3d.py`), then the depth's scale fitted against the SfM points in nerfstudio's frame
(`scale_align.py`) and written in the scene's own depth units. An image whose view sees fewer than
`scale_align.MIN_POINTS` SfM points gets the scene-wide scale (median of the fitted ones) and is
flagged `fallback` in the manifest. `priors/manifest.json` records the model file hash, input size,
execution provider, date, and per image the scale, points, inliers and residual. Images whose two
prior files and manifest entry exist are skipped, so an interrupted run resumes. Each file is
written to a temporary name and renamed. Normals are stored in the OpenCV camera frame.

Images are read by a `TrainingImageLoader`: the image file with its intrinsics, or, for a camera
with lens distortion, the image undistorted by nerfstudio's own function with the rewritten
intrinsics (`undistorted_loader`); the manifest records each image's `frame` ("file" or
"undistorted") so the datamanager knows whether the maps still need undistorting.
"""

from __future__ import annotations

import datetime
import json
import os
from pathlib import Path
from typing import Callable, Dict, Optional, Sequence, Tuple

import numpy as np
from PIL import Image

from sugar2d_method.frames import FLIP_YZ

from .metric3d import Metric3D, file_sha256
from .scale_align import fit_depth_scale

MANIFEST = "manifest.json"

# image index -> (RGB uint8 [H,W,3], pixel intrinsics [3,3], frame "file" | "undistorted")
TrainingImageLoader = Callable[[int], Tuple[np.ndarray, np.ndarray, str]]


def file_loader(image_paths: Sequence[Path], Ks: np.ndarray) -> TrainingImageLoader:
    """Images exactly as stored (pinhole cameras)."""
    return lambda i: (np.asarray(Image.open(image_paths[i]).convert("RGB")), Ks[i], "file")


def _save_npy(path: Path, arr: np.ndarray) -> None:
    tmp = path.with_name(f".{path.stem}.tmp.npy")
    np.save(tmp, arr)
    os.replace(tmp, path)


def _write_json(path: Path, data: dict) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(data, indent=2))
    os.replace(tmp, path)


def generate_priors(root: Path, model: Metric3D, image_paths: Sequence[Path], Ks: np.ndarray, c2ws: np.ndarray,
                    points: np.ndarray, dataparser_scale: float,
                    progress: Callable[[Sequence[int]], Sequence[int]] = lambda it: it,
                    load: Optional[TrainingImageLoader] = None) -> dict:
    """Write root/depth, root/normal and root/manifest.json for the images (cameras K [N,3,3] and
    OpenGL c2w [N,3|4,4] in nerfstudio's frame, SfM points [M,3] in that frame); `load` gives the
    image the network sees (default: the file with Ks); returns the manifest."""
    load = load or file_loader(image_paths, Ks)
    root = Path(root)
    for kind in ("depth", "normal"):
        (root / kind).mkdir(parents=True, exist_ok=True)
    manifest_path = root / MANIFEST
    manifest = json.loads(manifest_path.read_text()) if manifest_path.is_file() else {}
    sha = file_sha256(model.path)
    if manifest.get("model_sha256") not in (None, sha):
        manifest = {}  # another model: redo everything
    manifest.update({"model": str(model.path), "model_sha256": sha, "input_size": list(model.input_size),
                     "provider": model.provider, "normals": "predicted" if model.has_normals else "from depth",
                     "date": datetime.datetime.now().isoformat(timespec="seconds")})
    images: Dict[str, dict] = manifest.setdefault("images", {})
    pending = []
    for i, path in enumerate(image_paths):
        stem = Path(path).stem
        if stem in images and (root / "depth" / f"{stem}.npy").is_file() and (root / "normal" / f"{stem}.npy").is_file():
            continue
        pending.append(i)
    raw: Dict[int, np.ndarray] = {}
    for i in progress(pending):
        stem = Path(image_paths[i]).stem
        rgb, K, frame = load(i)
        pred = model.predict(rgb, K)
        c2w = np.eye(4)
        c2w[: c2ws.shape[1]] = c2ws[i][: c2ws.shape[1]]
        w2c = np.linalg.inv(c2w @ FLIP_YZ)
        try:
            fit = fit_depth_scale(pred.depth, K, w2c, points)
            images[stem] = {"scale": fit.scale, "points": fit.points, "inliers": fit.inliers,
                            "residual": fit.residual, "fallback": False, "frame": frame}
        except ValueError as exc:
            images[stem] = {"scale": None, "points": 0, "inliers": 0, "residual": None, "fallback": True,
                            "reason": str(exc), "frame": frame}
        raw[i] = pred.depth
        _save_npy(root / "normal" / f"{stem}.npy", pred.normal)
    fitted = [v["scale"] for v in images.values() if not v["fallback"]]
    if raw and not fitted:
        raise ValueError(f"{root}: no image sees enough SfM points to fit the prior depth scale")
    scene_scale = float(np.median(fitted)) if fitted else None
    manifest["scene_scale"] = scene_scale
    for i, depth in raw.items():
        stem = Path(image_paths[i]).stem
        entry = images[stem]
        if entry["fallback"]:
            entry["scale"] = scene_scale
        # scale-corrected depth in nerfstudio units -> the scene's own units
        _save_npy(root / "depth" / f"{stem}.npy", (depth * entry["scale"] / dataparser_scale).astype(np.float32))
    _write_json(manifest_path, manifest)
    return manifest
