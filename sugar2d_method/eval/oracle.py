"""The best a depth-fusion mesh can do on a synthetic scene: fuse its exact GT depth maps with
the TSDF settings the method uses, clean up as the method does (the largest component, and on a scene
with a ground every component the views see, as `mesh.keep-seen`: an object lying on the ground need
not be connected to it), and compare with the GT mesh (on a scene with a ground: in the object crop
of `object_crop.py`, as the method's mesh is evaluated)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Iterator

import numpy as np
import open3d as o3d
from PIL import Image

from sugar2d_method.eval.mesh_metrics import MeshMetrics
from sugar2d_method.eval.object_crop import ObjectRegion, compare_in_region
from sugar2d_method.frames import FLIP_YZ
from sugar2d_method.mesh.cleanup import SeenBy, keep_largest_components
from sugar2d_method.mesh.tsdf import TSDFConfig, TSDFSettings, fuse, resolve_settings

def load_transforms(scene: Path) -> dict:
    path = Path(scene) / "transforms.json"
    if not path.is_file():
        raise ValueError(f"SCENE: {path} not found (expected a nerfstudio-data scene)")
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: not valid JSON ({exc})") from exc


def frame_camera(meta: dict, frame: dict) -> tuple[np.ndarray, np.ndarray]:
    """Pixel intrinsics [3,3] and OpenCV camera-to-world [4,4] of a transforms.json frame."""
    get = lambda k: frame.get(k, meta.get(k))
    K = np.array([[get("fl_x"), 0, get("cx")], [0, get("fl_y"), get("cy")], [0, 0, 1.0]], dtype=np.float64)
    return K, np.asarray(frame["transform_matrix"], dtype=np.float64) @ FLIP_YZ


def true_camera(meta: dict, frame: dict) -> tuple[np.ndarray, np.ndarray]:
    """The camera the GT maps were rendered with: the frame's own, or for SfM-posed scenes the true
    pose `gt_transform_matrix` with the scene's true intrinsics."""
    if "gt_transform_matrix" not in frame:
        return frame_camera(meta, frame)
    return frame_camera(meta, {"transform_matrix": frame["gt_transform_matrix"]})


def gt_views(scene: Path, meta: dict) -> Iterator[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]:
    """(depth, rgb, K, w2c) per frame from the scene's GT depth maps, masked by the object masks."""
    synth = meta.get("sugar2d_synth")
    if not synth:
        raise ValueError(f"SCENE: {scene}/transforms.json has no sugar2d_synth block (not a sugar2d-synth scene with GT depth)")
    for frame in meta["frames"]:
        stem = Path(frame["file_path"]).stem
        depth = np.load(scene / synth["gt_depth_dir"] / f"{stem}.npy")
        if "mask_path" in frame:
            depth = depth * (np.asarray(Image.open(scene / frame["mask_path"])) >= 128)
        rgb = np.asarray(Image.open(scene / frame["file_path"]).convert("RGB"))
        K, c2w = true_camera(meta, frame)
        yield depth, rgb, K, np.linalg.inv(c2w)


def oracle(scene: Path, tsdf: TSDFConfig | None = None, samples: int = 200000) -> tuple[MeshMetrics, TSDFSettings, o3d.geometry.TriangleMesh]:
    scene = Path(scene)
    meta = load_transforms(scene)
    cameras = [true_camera(meta, f) for f in meta["frames"]]
    settings = resolve_settings(tsdf or TSDFConfig(), np.stack([c2w for _, c2w in cameras]))
    region = ObjectRegion.from_meta(meta)
    seen_by = None
    if region is not None and region.ground_y is not None:
        size = [(int(f.get("h", meta.get("h"))), int(f.get("w", meta.get("w")))) for f in meta["frames"]]
        seen_by = SeenBy([(K, np.linalg.inv(c2w), h, w) for (K, c2w), (h, w) in zip(cameras, size)])
    mesh = keep_largest_components(fuse(gt_views(scene, meta), settings), seen_by=seen_by)
    gt = o3d.io.read_triangle_mesh(str(scene / meta["sugar2d_synth"]["gt_mesh"]))
    metrics, _ = compare_in_region(np.asarray(gt.vertices), np.asarray(gt.triangles), np.asarray(mesh.vertices),
                                   np.asarray(mesh.triangles), region, samples=samples)
    return metrics, settings, mesh
