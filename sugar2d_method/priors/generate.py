"""Write a scene's prior folders from a prior source (`sugar2d-priors`, or `ns-train sugar2d` on demand).

A source is Metric3D (`metric3d.Metric3D`) or the user's own maps (`import_priors.ImportedPriors`):
`predict(stem, rgb, K)` gives a `Prediction` (raw depth, normals or None, confidence or None),
`depth_kind` says how its depth is aligned, `identity()` what the priors depend on and
`describe()` what else the manifest records. Per image, as the model trains on it:
- the depth is aligned against the SfM points in nerfstudio's frame (`scale_align.py`: a scale for
  metric/relative depth, a scale and shift in inverse depth for disparity), cut at the view's far
  limit (`far_factor` × the 95th-percentile SfM depth in the view; beyond it, e.g. sky, no prior),
  and written in the scene's own depth units. An image that sees fewer than
  `scale_align.MIN_POINTS` SfM points gets, for metric depth, the scene-wide scale (median of the
  fitted ones) and, for relative/disparity depth, no depth prior; it is flagged `fallback`;
- normals (OpenCV camera frame, facing the camera) are the source's, else derived from the aligned
  depth (2DGS's `depth_to_normal`; none where the depth is missing);
- a normal confidence, when the source predicts one, goes to `confidence/<stem>.npy`.
`priors/manifest.json` records the source (model file hashes, input size, execution provider, or
the imported folders and kinds), date, and per image the fit (scale, shift), points, inliers,
residual and far limit; it is rewritten after each image. Images whose prior files and manifest
entry exist are skipped, so an interrupted run resumes; a different source redoes everything. Each
file is written to a temporary name and renamed.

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
import torch
from PIL import Image

from rasterizer_cuda import normal_from_depth
from sugar2d_method.frames import FLIP_YZ

from .metric3d import Prediction, facing_unit_normals
from .scale_align import FAR_FACTOR, ScaleFit, far_limit, fit_depth_scale, fit_disparity_affine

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


def align(kind: str, raw: np.ndarray, K: np.ndarray, w2c: np.ndarray, points: np.ndarray) -> ScaleFit:
    """The per-image fit of a raw depth (metric/relative) or disparity map against the SfM points."""
    return (fit_disparity_affine if kind == "disparity" else fit_depth_scale)(raw, K, w2c, points)


def aligned_depth(kind: str, raw: np.ndarray, scale: float, shift: float, far: float) -> np.ndarray:
    """The raw map after its fit, in nerfstudio units; 0 where invalid or beyond `far`."""
    if kind == "disparity":
        inv = scale * raw + shift
        depth = np.where((raw > 0) & (inv > 0), 1.0 / np.maximum(inv, 1e-30), 0.0)
    else:
        depth = np.where(raw > 0, raw * scale, 0.0)
    return np.where(np.isfinite(depth) & (depth <= far), depth, 0.0).astype(np.float32)


def normals_from_depth(depth: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Camera-frame normals of a depth map (none next to a pixel without depth)."""
    d = torch.from_numpy(np.ascontiguousarray(depth))[..., None]
    normal = normal_from_depth(d, torch.eye(4), torch.as_tensor(K, dtype=torch.float32)).numpy()
    valid = depth > 0
    inner = valid.copy()
    inner[1:] &= valid[:-1]
    inner[:-1] &= valid[1:]
    inner[:, 1:] &= valid[:, :-1]
    inner[:, :-1] &= valid[:, 1:]
    return np.where(inner[..., None], normal, 0.0).astype(np.float32)


def _prior_paths(root: Path, stem: str) -> Dict[str, Path]:
    return {kind: root / kind / f"{stem}.npy" for kind in ("depth", "normal", "confidence")}


def generate_priors(root: Path, source, image_paths: Sequence[Path], Ks: np.ndarray, c2ws: np.ndarray,
                    points: np.ndarray, dataparser_scale: float,
                    progress: Callable[[Sequence[int]], Sequence[int]] = lambda it: it,
                    load: Optional[TrainingImageLoader] = None, far_factor: float = FAR_FACTOR) -> dict:
    """Write root/{depth,normal[,confidence]} and root/manifest.json for the images (cameras K
    [N,3,3] and OpenGL c2w [N,3|4,4] in nerfstudio's frame, SfM points [M,3] in that frame) from
    `source` (see the module docstring); `load` gives the image the source sees (default: the file
    with Ks); returns the manifest."""
    load = load or file_loader(image_paths, Ks)
    root = Path(root)
    for kind in ("depth", "normal", "confidence"):
        (root / kind).mkdir(parents=True, exist_ok=True)
    manifest_path = root / MANIFEST
    manifest = json.loads(manifest_path.read_text()) if manifest_path.is_file() else {}
    identity = {**source.identity(), "depth_kind": source.depth_kind, "far_factor": far_factor}
    if manifest.get("identity") != identity:
        manifest = {}  # another source or settings: redo everything
    manifest.update({"identity": identity, **identity, **source.describe(),
                     "date": datetime.datetime.now().isoformat(timespec="seconds")})
    images: Dict[str, dict] = manifest.setdefault("images", {})
    def done(stem: str) -> bool:
        paths = _prior_paths(root, stem)
        return stem in images and paths["depth"].is_file() and paths["normal"].is_file()

    pending = [i for i, p in enumerate(image_paths) if not done(Path(p).stem)]
    kind = source.depth_kind
    deferred: Dict[int, Tuple[Prediction, np.ndarray, float]] = {}  # metric fallbacks wait for the scene scale

    def write(i: int, pred: Prediction, K: np.ndarray, depth: Optional[np.ndarray]) -> None:
        stem = Path(image_paths[i]).stem
        paths = _prior_paths(root, stem)
        normal = pred.normal
        if normal is None:
            source_depth = depth if depth is not None else (pred.depth if kind == "relative" else None)
            normal = normals_from_depth(source_depth, K) if source_depth is not None else np.zeros((*pred.depth.shape, 3))
        _save_npy(paths["normal"], facing_unit_normals(normal, K))
        if pred.confidence is not None:
            _save_npy(paths["confidence"], pred.confidence.astype(np.float32))
        else:
            paths["confidence"].unlink(missing_ok=True)
        out = depth if depth is not None else np.zeros(pred.depth.shape, np.float32)
        _save_npy(paths["depth"], (out / dataparser_scale).astype(np.float32))  # nerfstudio units -> the scene's

    for i in progress(pending):
        stem = Path(image_paths[i]).stem
        rgb, K, frame = load(i)
        pred = source.predict(stem, rgb, K)
        c2w = np.eye(4)
        c2w[: c2ws.shape[1]] = c2ws[i][: c2ws.shape[1]]
        w2c = np.linalg.inv(c2w @ FLIP_YZ)
        far = far_limit(pred.depth.shape, K, w2c, points, far_factor)
        entry = {"frame": frame, "far": far if np.isfinite(far) else None}
        try:
            fit = align(kind, pred.depth, K, w2c, points)
            entry.update({"scale": fit.scale, "shift": fit.shift, "points": fit.points, "inliers": fit.inliers,
                          "residual": fit.residual, "fallback": False})
            depth = aligned_depth(kind, pred.depth, fit.scale, fit.shift, far)
        except ValueError as exc:
            entry.update({"scale": None, "shift": None, "points": 0, "inliers": 0, "residual": None,
                          "fallback": True, "reason": str(exc)})
            depth = None
            if kind == "metric":
                images[stem] = entry
                deferred[i] = (pred, K, far)
                continue
        write(i, pred, K, depth)
        images[stem] = entry
        _write_json(manifest_path, manifest)
    fitted = [v["scale"] for v in images.values() if not v["fallback"]]
    if deferred and not fitted:
        raise ValueError(f"{root}: no image sees enough SfM points to fit the prior depth scale")
    scene_scale = float(np.median(fitted)) if fitted else None
    manifest["scene_scale"] = scene_scale
    for i, (pred, K, far) in deferred.items():
        entry = images[Path(image_paths[i]).stem]
        entry["scale"] = scene_scale
        write(i, pred, K, aligned_depth(kind, pred.depth, scene_scale, 0.0, far))
    _write_json(manifest_path, manifest)
    return manifest
