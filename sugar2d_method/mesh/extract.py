"""Mesh extraction from a trained splat model (paper §2.2): render depth and colour from the
training cameras, mask, fuse into a TSDF (`tsdf.py`), marching cubes, clean-up (`cleanup.py`), and
optionally keep only the object (`object_select.py`: crop radius/box, ground removal, face budget).

Views are rendered and integrated one at a time (a generator feeds the fusion), so memory does not
grow with the number of views (2DGS keeps every rendered map in RAM), except with `border`, whose
check of the border pixels against the other views holds them all (`border.py`). Depth is zeroed where the
rendered alpha is below `alpha_threshold` (GOF/RaDe-GS; 2DGS does not) and outside the scene's masks.
Works for any nerfstudio model whose `get_outputs_for_camera` returns `rgb` and a z-depth: sugar2d
returns `depth` (median) and `expected_depth`; other splat models (splatfacto) only `depth`.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field
from typing import Callable, Iterator, Literal, Optional, Sequence

import numpy as np
import open3d as o3d
import torch
from nerfstudio.cameras.cameras import Cameras

from sugar2d_method.frames import FLIP_YZ, to_original_frame

from .border import View, drop_unconfirmed_border
from .cleanup import SeenBy, ViewCamera, keep_largest_components
from .object_select import CaptureGeometry, ObjectSelectConfig, select_object
from .tsdf import TSDFConfig, TSDFSettings, fuse, resolve_settings


@dataclass
class MeshExtractionConfig:
    """Paper §2.2 mesh extraction; TSDF defaults are 2DGS's bounded ones, derived from the cameras."""

    depth: Literal["median", "expected"] = "median"  # 2DGS DTU/TnT render median depth (depth_ratio 1)
    alpha_threshold: float = 0.5  # zero depth where rendered alpha < this (GOF/RaDe-GS); 0 = off (2DGS)
    use_masks: bool = True  # zero depth outside the scene's masks when it has them (2DGS DTU)
    tsdf: TSDFConfig = field(default_factory=TSDFConfig)  # voxel / sdf_trunc / depth_trunc (None = 2DGS default)
    resolution: Literal["images", "training"] = "images"  # render at the image files' size, or at the
    # (possibly down-scaled, camera-res-scale-factor) training size; 2DGS renders its training resolution
    components: int = 1  # keep this many largest connected components (2DGS DTU: num_cluster 1)
    keep_seen: Optional[bool] = None  # also keep the smaller components (min_triangles+) a training view sees, not hidden shells (cleanup.py; not in 2DGS); None: off in a run, the run's own in sugar2d-export
    min_triangles: int = 50  # and never components smaller than this (2DGS post_process_mesh)
    border: Optional[float] = None  # depth within this fraction of the image's shorter side from its edge is fused only where border_min_views views agree (border.py; not in 2DGS); None: off in a run, the run's own in sugar2d-export; 0 = off
    border_min_views: int = 5  # ... the view itself and the other views whose rendered depth agrees within the TSDF truncation
    select: ObjectSelectConfig = field(default_factory=ObjectSelectConfig)  # object-only crop / ground removal / face budget


def camera_matrices(cameras: Cameras, idx: int) -> tuple[np.ndarray, np.ndarray]:
    """Pixel intrinsics [3,3] and OpenCV world-to-camera [4,4] of camera `idx`."""
    c2w = np.eye(4)
    c2w[:3] = cameras.camera_to_worlds[idx].detach().cpu().numpy()
    K = cameras[idx : idx + 1].get_intrinsics_matrices()[0].detach().cpu().numpy().astype(np.float64)
    return K, np.linalg.inv(c2w @ FLIP_YZ)


def view_cameras(cameras: Cameras) -> list[ViewCamera]:
    """(K, OpenCV world-to-camera, height, width) of each camera."""
    return [(*camera_matrices(cameras, i), int(cameras.height[i]), int(cameras.width[i])) for i in range(len(cameras))]


def rendered_views(model, cameras: Cameras, cfg: MeshExtractionConfig,
                   mask_of: Optional[Callable[[int], Optional[np.ndarray]]] = None,
                   progress: Callable[[Sequence[int]], Sequence[int]] = lambda it: it) -> Iterator[View]:
    """Render each camera (no grad) and yield its masked depth, colour and camera, one at a time."""
    for idx in progress(range(len(cameras))):
        with torch.no_grad():
            out = model.get_outputs_for_camera(cameras[idx : idx + 1])
        if "rgb" not in out or "depth" not in out:
            raise ValueError(f"mesh extraction: the model's outputs have no rgb/depth (got {sorted(out)})")
        key = "expected_depth" if cfg.depth == "expected" and "expected_depth" in out else "depth"
        depth = out[key][..., 0].float().cpu().numpy().copy()
        if cfg.alpha_threshold > 0 and "accumulation" in out:
            depth[out["accumulation"][..., 0].cpu().numpy() < cfg.alpha_threshold] = 0.0
        if cfg.use_masks and mask_of is not None:
            mask = mask_of(idx)
            if mask is not None:
                depth[~mask] = 0.0
        depth[~np.isfinite(depth)] = 0.0
        rgb = (out["rgb"].clamp(0, 1).cpu().numpy() * 255).round().astype(np.uint8)
        K, w2c = camera_matrices(cameras, idx)
        yield depth, rgb, K, w2c


def opencv_c2ws(cameras: Cameras) -> np.ndarray:
    """OpenCV camera-to-world matrices [N,4,4] of nerfstudio cameras."""
    c2ws = np.tile(np.eye(4), (len(cameras), 1, 1))
    c2ws[:, :3] = cameras.camera_to_worlds.detach().cpu().numpy()
    return c2ws @ FLIP_YZ


def tsdf_settings(cameras: Cameras, cfg: MeshExtractionConfig) -> TSDFSettings:
    return resolve_settings(cfg.tsdf, opencv_c2ws(cameras))


def fuse_and_clean(views: Iterator[View], settings: TSDFSettings, cfg: MeshExtractionConfig,
                   geometry: Optional[CaptureGeometry] = None,
                   to_data_frame: Callable[[np.ndarray], np.ndarray] = lambda v: v) -> o3d.geometry.TriangleMesh:
    """TSDF-fuse streamed views, keep the largest component(s), then the object selection of
    `cfg.select` (`geometry`: the cameras' focus and up, needed by its radius and ground removal;
    `to_data_frame`: vertices to the data's frame, for its box). With `cfg.keep_seen` the views'
    cameras decide which smaller components stay; with `cfg.border` the views are held in memory and
    their border depth that few views confirm is left out (`border.py`)."""
    cameras: list[ViewCamera] = []

    def recorded(views: Iterator[View]) -> Iterator[View]:
        for view in views:
            cameras.append((view[2], view[3], *view[0].shape))
            yield view

    if cfg.border:
        views = iter(drop_unconfirmed_border(list(views), cfg.border, cfg.border_min_views, settings.sdf_trunc))
    mesh = fuse(recorded(views), settings)
    return clean_and_select(mesh, cfg, SeenBy(cameras) if cfg.keep_seen else None, geometry, to_data_frame)


def clean_and_select(mesh: o3d.geometry.TriangleMesh, cfg: MeshExtractionConfig, seen_by: Optional[SeenBy],
                     geometry: Optional[CaptureGeometry] = None,
                     to_data_frame: Callable[[np.ndarray], np.ndarray] = lambda v: v,
                     clean: bool = True) -> o3d.geometry.TriangleMesh:
    """Keep the largest component(s) (`clean`), then the object selection of `cfg.select`. One
    `seen_by` serves both, so the crop's pieces are judged by the density the whole mesh asked for."""
    if clean:
        mesh = keep_largest_components(mesh, cfg.components, cfg.min_triangles, seen_by)
        if len(mesh.triangles) == 0:
            raise ValueError(f"mesh clean-up left no triangles (no component has {cfg.min_triangles}+ triangles)")
    if geometry is None and (cfg.select.radius > 0 or cfg.select.remove_ground or cfg.select.object_only == "on"):
        raise ValueError("mesh selection: radius / remove_ground need the cameras' geometry")
    return select_object(mesh, cfg.select, geometry, to_data_frame, cfg.components, cfg.min_triangles, seen_by)


def pipeline_mask_getter(pipeline, cameras: Cameras) -> Callable[[int], Optional[np.ndarray]]:
    """Masks of the training views as the model saw them (undistorted), nearest-resized to `cameras`."""
    cached = pipeline.datamanager.cached_train

    def mask_of(idx: int) -> Optional[np.ndarray]:
        m = cached[idx].get("mask")
        if m is None:
            return None
        size = (int(cameras.height[idx]), int(cameras.width[idx]))
        m = m[..., 0].float()[None, None].cpu()
        if tuple(m.shape[2:]) != size:
            m = torch.nn.functional.interpolate(m, size=size, mode="nearest")
        return m[0, 0].numpy() > 0.5

    return mask_of


def mesh_from_pipeline(pipeline, cfg: MeshExtractionConfig,
                       progress: Callable[[Sequence[int]], Sequence[int]] = lambda it: it) -> tuple[o3d.geometry.TriangleMesh, TSDFSettings]:
    """The stage-1 mesh of a nerfstudio pipeline, in its normalised frame."""
    _ = pipeline.datamanager.cached_train  # caches and undistorts the images (rewrites the intrinsics)
    cameras = copy.deepcopy(pipeline.datamanager.train_dataset.cameras)
    if cfg.resolution == "images":
        cameras.rescale_output_resolution(1.0 / pipeline.datamanager.config.camera_res_scale_factor)
    mask_of = pipeline_mask_getter(pipeline, cameras)
    cameras = cameras.to(pipeline.device)
    settings = tsdf_settings(cameras, cfg)
    was_training = pipeline.model.training
    pipeline.model.eval()
    outputs = pipeline.datamanager.train_dataparser_outputs
    transform, scale = outputs.dataparser_transform.numpy(), float(outputs.dataparser_scale)
    try:
        mesh = fuse_and_clean(rendered_views(pipeline.model, cameras, cfg, mask_of, progress), settings, cfg,
                              CaptureGeometry.from_cameras(opencv_c2ws(cameras)),
                              lambda v: to_original_frame(v, transform, scale))
    finally:
        pipeline.model.train(was_training)
    return mesh, settings
