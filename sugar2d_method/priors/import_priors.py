"""Bring-your-own priors: depth and normal maps from any network, read per image and aligned like Metric3D's.

Files are named by image stem in one folder per kind: `.npy` (float [H,W] depth, [H,W,3] or
[3,H,W] normals), single-channel 8/16-bit `.png` depth (counts × `depth_unit`), RGB 8/16-bit `.png`
normals ((n + 1) / 2 per channel, as Omnidata/DSINE/Marigold write them), or `.exr` (OpenCV's
reader). A map of another size than its image is resized to it (same aspect ratio required). Depth
kinds (`depth_kind`): `metric` and `relative` get a per-image scale fitted against the SfM points,
`disparity` (affine-invariant inverse depth: Depth Anything, MiDaS) a per-image scale and shift in
inverse depth (`scale_align.py`). Normals are in the camera frame (`opencv`: x right, y down,
z forward; `opengl`: x right, y up, z backward) or the data's world frame (the frame of
transforms.json / COLMAP); without a normal folder they are derived from the aligned depth.
Non-finite or non-positive values mean "no prior".
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Dict, Literal, Optional, Sequence

import cv2
import numpy as np

from .metric3d import Prediction

DepthKind = Literal["metric", "relative", "disparity"]
EXTENSIONS = (".npy", ".png", ".exr")
OPENGL_TO_OPENCV = np.diag([1.0, -1.0, -1.0])


@dataclass
class ImportSettings:
    depth_dir: Path  # <stem>.npy|.png|.exr depth maps
    normal_dir: Optional[Path] = None  # <stem>.npy|.png|.exr normal maps; None = derive from depth
    depth_kind: DepthKind = "relative"  # how the depth relates to the scene (see the module docstring)
    depth_unit: float = 0.001  # metres per count of an integer PNG depth (any unit works: the fit absorbs it)
    normal_frame: Literal["camera", "world"] = "camera"
    normal_axes: Literal["opencv", "opengl"] = "opencv"  # camera-frame axis convention of the normals


def find_files(folder: Path, stems: Sequence[str], what: str) -> Dict[str, Path]:
    """One file per stem in `folder`; one ValueError naming the missing or ambiguous ones otherwise."""
    if not folder.is_dir():
        raise ValueError(f"{folder}: {what} folder not found")
    by_stem: Dict[str, list] = {}
    for p in folder.iterdir():
        if p.suffix.lower() in EXTENSIONS:
            by_stem.setdefault(p.stem, []).append(p)
    missing = [s for s in stems if s not in by_stem]
    twice = [s for s in stems if len(by_stem.get(s, [])) > 1]
    if missing or twice:
        parts = ([f"no {what} file for {len(missing)} image(s): {', '.join(missing[:8])}"] if missing else []) + \
                ([f"several files for {', '.join(twice[:8])}"] if twice else [])
        raise ValueError(f"{folder}: {'; '.join(parts)} (expected <image stem>{'|'.join(EXTENSIONS)})")
    return {s: by_stem[s][0] for s in stems}


def _read(path: Path) -> np.ndarray:
    if path.suffix.lower() == ".npy":
        try:
            return np.asarray(np.load(path))
        except (OSError, ValueError) as exc:
            raise ValueError(f"{path}: unreadable .npy ({exc})") from None
    if path.suffix.lower() == ".exr":
        os.environ.setdefault("OPENCV_IO_ENABLE_OPENEXR", "1")  # OpenCV reads EXR only when asked to
    arr = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if arr is None:
        raise ValueError(f"{path}: not a readable image")
    if arr.ndim == 3:
        arr = arr[..., :3][..., ::-1]  # OpenCV's BGR -> RGB (alpha dropped)
    return arr


def read_depth(path: Path, unit: float) -> np.ndarray:
    """A depth/disparity map [H,W] float32 (see the module docstring); invalid values become 0."""
    arr = _read(path)
    if arr.ndim == 3 and 1 in (arr.shape[0], arr.shape[-1]):
        arr = arr.reshape(arr.shape[1:] if arr.shape[0] == 1 else arr.shape[:2])
    if arr.ndim != 2:
        raise ValueError(f"{path}: depth must be one channel [H,W], got shape {list(arr.shape)}"
                         + (" (a colour-mapped picture is not a depth map)" if arr.ndim == 3 else ""))
    if arr.dtype.kind in "ui":
        if path.suffix.lower() == ".npy":
            raise ValueError(f"{path}: integer .npy depth; save float depth, or a 16-bit PNG with --depth-unit")
        arr = arr.astype(np.float64) * unit
    elif arr.dtype.kind != "f":
        raise ValueError(f"{path}: depth of dtype {arr.dtype}, expected float or integer PNG counts")
    arr = arr.astype(np.float32)
    return np.where(np.isfinite(arr) & (arr > 0), arr, 0.0).astype(np.float32)


def read_normal(path: Path) -> np.ndarray:
    """A normal map [H,W,3] float32 in [-1, 1] (integer PNGs decoded from (n + 1) / 2)."""
    arr = _read(path)
    if arr.ndim == 3 and arr.shape[0] == 3 and arr.shape[-1] != 3:
        arr = arr.transpose(1, 2, 0)
    if arr.ndim != 3 or arr.shape[-1] != 3:
        raise ValueError(f"{path}: normals must be [H,W,3] or [3,H,W], got shape {list(arr.shape)}")
    if arr.dtype.kind in "ui":
        arr = arr.astype(np.float64) / np.iinfo(arr.dtype).max * 2.0 - 1.0
    arr = np.asarray(arr, dtype=np.float32)
    return np.where(np.isfinite(arr), arr, 0.0).astype(np.float32)


def fit_to_image(arr: np.ndarray, shape: tuple, path: Path) -> np.ndarray:
    """Resize a map to the image's (H, W) (bilinear, invalid pixels kept out of the blend)."""
    h, w = shape
    ph, pw = arr.shape[:2]
    if (ph, pw) == (h, w):
        return arr
    if abs(ph * w - pw * h) > max(h, w):
        raise ValueError(f"{path}: {ph}x{pw}, but its image is {h}x{w} (the aspect ratios differ)")
    valid = (np.abs(arr).reshape(ph, pw, -1).sum(-1) > 0).astype(np.float32)
    weight = cv2.resize(valid, (w, h), interpolation=cv2.INTER_LINEAR)
    out = cv2.resize(arr * valid.reshape(ph, pw, *([1] * (arr.ndim - 2))), (w, h), interpolation=cv2.INTER_LINEAR)
    out = out.reshape(h, w, *arr.shape[2:])
    keep = (weight > 0.999).reshape(h, w, *([1] * (arr.ndim - 2)))
    return np.where(keep, out / np.maximum(weight, 1e-6).reshape(keep.shape), 0.0).astype(np.float32)


class ImportedPriors:
    """A prior source (like `Metric3D`) reading the user's maps; `world_to_camera[stem]` rotates
    world-frame normals (the data's frame) into the OpenCV camera frame."""

    def __init__(self, settings: ImportSettings, stems: Sequence[str],
                 world_to_camera: Optional[Dict[str, np.ndarray]] = None) -> None:
        self.settings = settings
        self.depth_kind = settings.depth_kind
        self.depth_files = find_files(Path(settings.depth_dir), stems, "depth")
        self.normal_files = find_files(Path(settings.normal_dir), stems, "normal") if settings.normal_dir else None
        if settings.normal_frame == "world" and self.normal_files is not None and world_to_camera is None:
            raise ValueError("--normal-frame world needs the cameras' rotations")
        if not settings.depth_unit > 0:
            raise ValueError(f"--depth-unit {settings.depth_unit}: must be positive")
        self.world_to_camera = world_to_camera or {}
        self.has_normals = self.normal_files is not None
        self.has_confidence = False

    def identity(self) -> Dict:
        s = self.settings
        return {"source": "import", "depth_dir": str(Path(s.depth_dir).resolve()),
                "normal_dir": str(Path(s.normal_dir).resolve()) if s.normal_dir else None,
                "depth_kind": s.depth_kind, "depth_unit": s.depth_unit, "normal_frame": s.normal_frame,
                "normal_axes": s.normal_axes}

    def describe(self) -> Dict:
        return {"normals": "imported" if self.has_normals else "from depth", "confidence": "none"}

    def predict(self, stem: str, image: np.ndarray, K: np.ndarray) -> Prediction:
        shape = image.shape[:2]
        path = self.depth_files[stem]
        depth = fit_to_image(read_depth(path, self.settings.depth_unit), shape, path)
        normal = None
        if self.normal_files is not None:
            npath = self.normal_files[stem]
            normal = fit_to_image(read_normal(npath), shape, npath)
            if self.settings.normal_frame == "world":
                normal = normal @ self.world_to_camera[stem].T
            elif self.settings.normal_axes == "opengl":
                normal = normal @ OPENGL_TO_OPENCV
        return Prediction(depth, normal, None)
