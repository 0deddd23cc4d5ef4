"""TSDF fusion of depth maps into a mesh (paper §2.2, 2DGS `extract_mesh_bounded`).

Open3D's tensor `VoxelBlockGrid` on the CPU: the legacy `ScalableTSDFVolume` of open3d 0.20
returns empty meshes (checked), the tensor grid does not. Views are integrated one at a time, so
memory does not grow with the number of views. Defaults follow 2DGS's bounded TSDF, expressed
through the camera geometry so they hold in any frame and scale: radius = smallest camera
distance to the point nearest all optical axes, depth_trunc = 2 radius, voxel = depth_trunc /
1024, sdf_trunc = 5 voxel.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable, Optional

import numpy as np
import open3d as o3d
import open3d.core as o3c


@dataclass
class TSDFConfig:
    """TSDF settings; None = derived from the cameras as 2DGS does."""

    voxel_size: Optional[float] = None  # 2DGS: depth_trunc / mesh_res (1024)
    sdf_trunc: Optional[float] = None  # 2DGS: 5 x voxel_size
    depth_trunc: Optional[float] = None  # 2DGS: 2 x scene radius
    mesh_res: int = 1024  # 2DGS bounded mesh resolution
    weight_threshold: float = 0.5  # mesh voxels observed by >= 1 view (weights count views), as 2DGS


@dataclass
class TSDFSettings:
    voxel_size: float
    sdf_trunc: float
    depth_trunc: float
    weight_threshold: float


def focus_point(c2ws: np.ndarray) -> np.ndarray:
    """Least-squares point nearest to all optical axes (2DGS `focus_point_fn`); OpenCV c2w [N,4,4]."""
    origins, dirs = c2ws[:, :3, 3], c2ws[:, :3, 2]
    m = np.eye(3)[None] - dirs[:, :, None] * dirs[:, None, :]
    return np.linalg.lstsq(m.sum(0), (m @ origins[:, :, None]).sum(0), rcond=None)[0][:, 0]


def resolve_settings(cfg: TSDFConfig, c2ws: np.ndarray) -> TSDFSettings:
    """Fill the unset fields of `cfg` from the camera geometry."""
    if cfg.depth_trunc is not None:
        depth_trunc = cfg.depth_trunc
    else:
        depth_trunc = 2.0 * float(np.linalg.norm(c2ws[:, :3, 3] - focus_point(c2ws)[None], axis=1).min())
    voxel = cfg.voxel_size if cfg.voxel_size is not None else depth_trunc / cfg.mesh_res
    trunc = cfg.sdf_trunc if cfg.sdf_trunc is not None else 5.0 * voxel
    for name, v in (("voxel_size", voxel), ("sdf_trunc", trunc), ("depth_trunc", depth_trunc)):
        if not v > 0:
            raise ValueError(f"TSDF {name}: expected a positive value, got {v}")
    return TSDFSettings(voxel, trunc, depth_trunc, cfg.weight_threshold)


class TSDFFusion:
    """Integrate (depth, colour, camera) views one by one, then extract a triangle mesh."""

    def __init__(self, settings: TSDFSettings) -> None:
        self.s = settings
        self.device = o3c.Device("CPU:0")
        self.grid = o3d.t.geometry.VoxelBlockGrid(
            attr_names=("tsdf", "weight", "color"), attr_dtypes=(o3c.float32, o3c.float32, o3c.float32),
            attr_channels=((1), (1), (3)), voxel_size=settings.voxel_size, block_resolution=8,
            block_count=50000, device=self.device)
        self.views = 0

    def integrate(self, depth: np.ndarray, rgb: np.ndarray, K: np.ndarray, w2c: np.ndarray) -> None:
        """depth [H,W] z-depth (0 = no data), rgb [H,W,3] uint8, K [3,3], world-to-camera (OpenCV) [4,4]."""
        depth_img = o3d.t.geometry.Image(o3c.Tensor(np.ascontiguousarray(depth, dtype=np.float32)))
        color_img = o3d.t.geometry.Image(o3c.Tensor(np.ascontiguousarray(rgb, dtype=np.float32) / 255.0))
        intr = o3c.Tensor(K, dtype=o3c.float64)
        extr = o3c.Tensor(w2c, dtype=o3c.float64)
        mult = self.s.sdf_trunc / self.s.voxel_size
        if not ((depth > 0) & (depth < self.s.depth_trunc)).any():
            return  # nothing in range (open3d aborts on a view that touches no block)
        try:
            blocks = self.grid.compute_unique_block_coordinates(depth_img, intr, extr, depth_scale=1.0,
                                                                depth_max=self.s.depth_trunc, trunc_voxel_multiplier=mult)
        except RuntimeError as exc:  # open3d samples the depth sparsely: a few valid pixels may touch no block
            if "No block is touched" in str(exc):
                return
            raise
        self.grid.integrate(blocks, depth_img, color_img, intr, intr, extr, depth_scale=1.0,
                            depth_max=self.s.depth_trunc, trunc_voxel_multiplier=mult)
        self.views += 1

    def extract(self) -> o3d.geometry.TriangleMesh:
        """Marching-cubes mesh with vertex colours; ValueError if the volume holds no surface."""
        if self.views == 0:
            raise ValueError("TSDF fusion: no view had valid depth within depth_trunc; nothing to mesh")
        try:
            mesh = self.grid.extract_triangle_mesh(weight_threshold=self.s.weight_threshold).to_legacy()
        except RuntimeError as exc:  # open3d raises on an empty extraction when colours are attached
            raise ValueError(f"TSDF fusion produced an empty mesh ({exc})") from exc
        if len(mesh.triangles) == 0:
            raise ValueError("TSDF fusion produced an empty mesh; check depth_trunc, masks and voxel size")
        return mesh


def fuse(views: Iterable[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]], settings: TSDFSettings) -> o3d.geometry.TriangleMesh:
    """Fuse an iterable of (depth, rgb, K, w2c) views (consumed one at a time)."""
    fusion = TSDFFusion(settings)
    for depth, rgb, K, w2c in views:
        fusion.integrate(depth, rgb, K, w2c)
    return fusion.extract()
