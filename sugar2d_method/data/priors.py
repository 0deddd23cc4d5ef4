"""The on-disk layout of per-image depth and normal priors, and its validation.

Layout (any prior source may write it; `sugar2d-synth --priors` and the Metric3D issue do):
  <data>/priors/depth/<image stem>.npy   float32 [H,W] z-depth along the camera axis in the units of
                                         the scene's poses (transforms.json / COLMAP), already
                                         scale-corrected; 0 or non-finite = no prior there
  <data>/priors/normal/<image stem>.npy  float32 [H,W,3] unit normal in the OpenCV camera frame
                                         (x right, y down, z forward), facing the camera; 0 = none
  <data>/priors/confidence/<image stem>.npy  optional: float32 [H,W] normal confidence (Metric3D's κ,
                                         higher = surer; a weight of Ln with
                                         --pipeline.model.normal-prior-confidence); all images or none
[H,W] is the size of the image file on disk (before nerfstudio's undistortion or down-scaling),
except for images that `priors/manifest.json` lists with `"frame": "undistorted"` (what
`sugar2d-priors` writes for a camera with lens distortion: the network saw the undistorted image,
so its maps are already in nerfstudio's undistorted pixel grid and are not undistorted again).
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Dict, List, Optional, Sequence

import json

import numpy as np

PRIOR_KINDS = ("depth", "normal")
OPTIONAL_KINDS = ("confidence",)
PRIOR_CHANNELS = {"depth": None, "normal": 3, "confidence": None}


@dataclass(frozen=True)
class PriorFiles:
    """Prior file paths of a scene, keyed by image stem."""

    root: Path
    depth: Dict[str, Path]
    normal: Dict[str, Path]
    undistorted: frozenset = frozenset()  # stems whose maps are in the undistorted training frame
    confidence: Optional[Dict[str, Path]] = None  # normal confidence maps, when the source predicted them


def undistorted_stems(root: Path) -> frozenset:
    """Stems that `root/manifest.json` marks as written in nerfstudio's undistorted image frame."""
    path = root / "manifest.json"
    if not path.is_file():
        return frozenset()
    try:
        images = json.loads(path.read_text()).get("images", {})
    except (json.JSONDecodeError, AttributeError) as exc:
        raise ValueError(f"{path}: not a prior manifest ({exc})") from None
    return frozenset(s for s, e in images.items() if isinstance(e, dict) and e.get("frame") == "undistorted")


def image_stems(image_paths: Sequence[Path]) -> List[str]:
    """Stems of the images; priors are keyed by them, so they must be unique."""
    stems = [Path(p).stem for p in image_paths]
    dups = sorted(s for s, n in Counter(stems).items() if n > 1)
    if dups:
        raise ValueError(f"images: prior files are keyed by image stem, but these stems repeat: {', '.join(dups[:10])}")
    return stems


def _names(items: Sequence[str], limit: int = 10) -> str:
    shown = ", ".join(sorted(items)[:limit])
    return shown + (f" (+{len(items) - limit} more)" if len(items) > limit else "")


def find_prior_files(root: Path, image_paths: Sequence[Path], image_sizes: Sequence[tuple]) -> PriorFiles:
    """Check that `root` holds exactly one depth and one normal prior per image, each of the
    image's size (W, H) (any size for maps in the undistorted frame: their size is checked against
    the undistorted image when it is loaded); raise one ValueError naming every offending file otherwise."""
    stems = image_stems(image_paths)
    undistorted = undistorted_stems(root)
    found: Dict[str, Dict[str, Path]] = {}
    for kind in PRIOR_KINDS + OPTIONAL_KINDS:
        folder = root / kind
        if kind in OPTIONAL_KINDS and not (folder.is_dir() and any(folder.glob("*.npy"))):
            continue
        if not folder.is_dir():
            raise ValueError(f"{folder}: prior folder not found (expected {kind} priors <image stem>.npy for every image; "
                             "see sugar2d_method/data/priors.py for the layout)")
        files = {p.stem: p for p in folder.glob("*.npy")}
        missing = [s for s in stems if s not in files]
        extra = [s for s in files if s not in set(stems)]
        if missing or extra:
            parts = ([f"missing for {len(missing)} image(s): {_names(missing)}"] if missing else []) + \
                    ([f"{len(extra)} file(s) match no image: {_names(extra)}"] if extra else [])
            raise ValueError(f"{folder}: {'; '.join(parts)}")
        bad = []
        for stem, (w, h) in zip(stems, image_sizes):
            path = files[stem]
            try:
                arr = np.load(path, mmap_mode="r")
            except (OSError, ValueError) as exc:
                bad.append(f"{path.name} (unreadable: {exc})")
                continue
            want = (h, w) if PRIOR_CHANNELS[kind] is None else (h, w, PRIOR_CHANNELS[kind])
            if stem in undistorted:
                ok = arr.ndim == len(want) and arr.shape[2:] == want[2:]
            else:
                ok = arr.shape == want
            if not ok or arr.dtype.kind != "f":
                shown = ["H", "W", *want[2:]] if stem in undistorted else list(want)
                bad.append(f"{path.name} (shape {list(arr.shape)} {arr.dtype}, expected float {shown})")
        if bad:
            raise ValueError(f"{folder}: {len(bad)} prior file(s) do not match their image: {_names(bad, 5)}")
        found[kind] = {s: files[s] for s in stems}
    return PriorFiles(root=root, depth=found["depth"], normal=found["normal"], undistorted=undistorted & set(stems),
                      confidence=found.get("confidence"))


def load_prior(path: Path, kind: str) -> np.ndarray:
    """A prior as float32, [H,W,1] for depth and confidence, [H,W,3] for normals; invalid entries are 0."""
    arr = np.asarray(np.load(path), dtype=np.float32)
    if PRIOR_CHANNELS[kind] is None:
        arr = arr[..., None]
    arr = np.where(np.isfinite(arr), arr, 0.0).astype(np.float32)
    if PRIOR_CHANNELS[kind] is None:
        arr[arr < 0] = 0.0
    return arr
