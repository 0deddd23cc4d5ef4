"""Keep the object of an object capture: crop, ground removal and a face budget for the fused mesh.

A capture without masks fuses everything the cameras saw: the ground the object stands on, the room
or the horizon behind it. `object_only` says whether the mesh is reduced to the object at the
cameras' focus: "on" = `radius` (`OBJECT_RADIUS` when not set) and `remove_ground`; "auto" = "on"
for an object capture, i.e. when at least `CONVERGING_FRACTION` of the cameras have the focus point
within `FOCUS_CONE_DEG` of their optical axis (a walk-through or forward-facing capture is left
whole); "off" = only the options given. `sugar2d-export mesh` uses "auto"; the stage-1 mesh a run
writes for stage 2 (`--pipeline.model.mesh.select`) uses "off". Applied after the
largest-component clean-up, in this order:
- `radius` > 0: keep the triangles whose vertices all lie within `radius` × R of the cameras' focus
  point (the point nearest all optical axes; R = the smallest camera distance to it, 2DGS's
  bounded-scene radius), so the object at the focus stays and the far background goes;
- `box`: keep the triangles inside an axis-aligned box given in the data's frame (transforms.json /
  COLMAP coordinates);
- `remove_ground`: find the dominant plane of the mesh (RANSAC on its vertices, within
  `PLANE_TOLERANCE` × R) and, if it holds at least `GROUND_MIN_FRACTION` of the vertices, faces up
  (within `GROUND_MAX_TILT_DEG`; up is orthogonal to the level cameras' x axes) and lies below the
  focus point, keep only what stands on it: the object is the largest connected piece more than
  `GROUND_BAND` × R above the plane, its footprint the cells of that size on the plane under it
  (grown by one cell), and what lies over the footprint more than `PLANE_TOLERANCE` × R above the
  plane stays (the object down to its base, pieces of it cut off from it); the ground, its bumps and
  the fringes around the object go;
then the largest connected component(s) again (`components`; with the cameras given, also the
smaller components they see), and `target_faces` > 0 decimates (quadric error) to at most that many
triangles; left unset, an object-only mesh gets `OBJECT_FACES` and any other mesh keeps all.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Callable, Literal, Optional, Tuple

import numpy as np
import open3d as o3d

from .cleanup import SeenBy, keep_largest_components
from .tsdf import focus_point

PLANE_TOLERANCE = 0.01  # RANSAC inlier distance, × R
GROUND_BAND = 0.02  # what lies this close above the ground plane (× R) goes with it
GROUND_MIN_FRACTION = 0.2  # a ground holds at least this fraction of the mesh's vertices
GROUND_MAX_TILT_DEG = 25.0  # and its normal is within this angle of the cameras' up direction
OBJECT_RADIUS = 1.0  # object_only's crop radius, × R: the object lies nearer the focus than the nearest camera
FOCUS_CONE_DEG = 20.0  # an object capture's cameras have the focus within this angle of their axis
CONVERGING_FRACTION = 0.8  # ... at least this fraction of them
OBJECT_FACES = 300_000  # object_only's face budget when none is given: an asset-sized object (2DGS's voxel, depth_trunc / 1024, gives an object 250-350k triangles)


@dataclass
class ObjectSelectConfig:
    """What of the fused mesh is kept (see sugar2d_method/mesh/object_select.py); all off by default."""

    object_only: Literal["auto", "on", "off"] = "off"  # the object at the cameras' focus: radius (default 1) + ground removal; auto = for object captures
    radius: float = 0.0  # keep within radius × (smallest camera distance to the focus point) of the focus; 0 = off
    box: Optional[Tuple[float, float, float, float, float, float]] = None  # xmin ymin zmin xmax ymax zmax, data frame
    remove_ground: bool = False  # drop the dominant plane under the object (RANSAC) and what lies below it
    target_faces: Optional[int] = None  # decimate to at most this many triangles (quadric); 0 = keep all; None = OBJECT_FACES for an object-only mesh, else all


@dataclass(frozen=True)
class CaptureGeometry:
    focus: np.ndarray  # [3] the point nearest all optical axes (mesh frame)
    radius: float  # smallest camera distance to it
    up: np.ndarray  # [3] the world's up direction as the cameras see it (unit)
    converging: float = 1.0  # fraction of the cameras with the focus within FOCUS_CONE_DEG of their axis

    @property
    def object_capture(self) -> bool:
        return self.converging >= CONVERGING_FRACTION

    @classmethod
    def from_cameras(cls, c2ws: np.ndarray) -> "CaptureGeometry":
        """From OpenCV camera-to-world matrices [N,4,4] in the mesh's frame."""
        focus = focus_point(c2ws)
        # photos are held level: every camera's x axis is horizontal, so up is the direction most
        # orthogonal to all of them, signed like the cameras' up (-y in OpenCV)
        up = np.linalg.svd(c2ws[:, :3, 0])[2][-1]
        if up @ -c2ws[:, :3, 1].mean(0) < 0:
            up = -up
        to_focus = focus - c2ws[:, :3, 3]
        cos = (to_focus * c2ws[:, :3, 2]).sum(1) / np.maximum(np.linalg.norm(to_focus, axis=1), 1e-12)
        converging = float((cos >= np.cos(np.radians(FOCUS_CONE_DEG))).mean())
        return cls(focus, float(np.linalg.norm(c2ws[:, :3, 3] - focus, axis=1).min()), up, converging)


def resolve(cfg: ObjectSelectConfig, geometry: Optional[CaptureGeometry]) -> Tuple[ObjectSelectConfig, str]:
    """`cfg` with `object_only` turned into its radius, ground removal and face budget (an unset
    `target_faces` into a number), and a note saying what it did (empty when nothing is added)."""
    if cfg.object_only not in ("auto", "on", "off"):
        raise ValueError(f"object selection: object_only expected auto, on or off, got {cfg.object_only!r}")
    whole = replace(cfg, object_only="off", target_faces=cfg.target_faces or 0)
    if cfg.object_only == "off" or geometry is None:
        return whole, ""
    if cfg.object_only == "auto" and not geometry.object_capture:
        return whole, (f"object_only auto: not an object capture ({100 * geometry.converging:.0f}% "
                       f"of the cameras look at a common focus), the whole scene is kept")
    radius = cfg.radius if cfg.radius > 0 else OBJECT_RADIUS
    faces = OBJECT_FACES if cfg.target_faces is None else cfg.target_faces
    why = "the cameras converge on a focus" if cfg.object_only == "auto" else "asked"
    budget = f", at most {faces} faces (--extraction.select.target-faces N; 0 keeps all)" if faces else ""
    return (replace(cfg, object_only="off", radius=radius, remove_ground=True, target_faces=faces),
            f"object only ({why}): within {radius:g} × {geometry.radius:.3g} of the focus, ground removed{budget} "
            "(--extraction.select.object-only off keeps the whole scene)")


def _keep_vertices(mesh: o3d.geometry.TriangleMesh, keep: np.ndarray) -> o3d.geometry.TriangleMesh:
    """The triangles whose three vertices are all kept."""
    out = o3d.geometry.TriangleMesh(mesh)
    tris = np.asarray(out.triangles)
    out.remove_triangles_by_mask(~keep[tris].all(axis=1))
    out.remove_unreferenced_vertices()
    return out


def ground_plane(mesh: o3d.geometry.TriangleMesh, geometry: CaptureGeometry) -> Optional[np.ndarray]:
    """The ground plane (a, b, c, d) with unit normal pointing up, or None (see the module docstring)."""
    vertices = np.asarray(mesh.vertices)
    if len(vertices) < 3:
        return None
    o3d.utility.random.seed(0)
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(vertices))
    plane, inliers = pcd.segment_plane(PLANE_TOLERANCE * geometry.radius, 3, 1000)
    plane = np.asarray(plane, dtype=np.float64)
    plane /= np.linalg.norm(plane[:3])
    if plane[:3] @ geometry.up < 0:
        plane = -plane
    tilt = np.degrees(np.arccos(np.clip(plane[:3] @ geometry.up, -1, 1)))
    above = plane[:3] @ geometry.focus + plane[3] > 0
    if len(inliers) < GROUND_MIN_FRACTION * len(vertices) or tilt > GROUND_MAX_TILT_DEG or not above:
        return None
    return plane


def standing_on(mesh: o3d.geometry.TriangleMesh, plane: np.ndarray, radius: float) -> np.ndarray:
    """Per vertex: whether it stays when the ground `plane` goes (see the module docstring)."""
    vertices = np.asarray(mesh.vertices)
    height = vertices @ plane[:3] + plane[3]
    cell = GROUND_BAND * radius
    high = _keep_vertices(mesh, height > cell)
    if len(high.triangles) == 0:
        return np.zeros(len(vertices), dtype=bool)
    labels = np.asarray(high.cluster_connected_triangles()[0])
    tris = np.asarray(high.triangles)[labels == np.bincount(labels).argmax()]
    e1 = np.cross(plane[:3], [1.0, 0.0, 0.0] if abs(plane[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(plane[:3], e1)

    def cells(points: np.ndarray) -> np.ndarray:  # one integer key per footprint cell
        ij = np.floor(np.stack([points @ e1, points @ e2], axis=1) / cell).astype(np.int64)
        return ij[:, 0] * (1 << 32) + ij[:, 1]

    under = np.unique(cells(np.asarray(high.vertices)[np.unique(tris)]))
    grown = np.unique((under[:, None] + np.array([di * (1 << 32) + dj for di in (-1, 0, 1) for dj in (-1, 0, 1)])).ravel())
    return np.isin(cells(vertices), grown) & (height > PLANE_TOLERANCE * radius)


def select_object(mesh: o3d.geometry.TriangleMesh, cfg: ObjectSelectConfig, geometry: CaptureGeometry,
                  to_data_frame: Callable[[np.ndarray], np.ndarray], components: int = 1,
                  min_triangles: int = 50, seen_by: Optional[SeenBy] = None) -> o3d.geometry.TriangleMesh:
    """`mesh` (in the cameras' frame) reduced as `cfg` says; `to_data_frame` maps its vertices to the
    data's frame (for `box`); `seen_by`: the views whose seen components also stay (cleanup.py)."""
    cfg, _ = resolve(cfg, geometry)
    if cfg.radius < 0 or cfg.target_faces < 0:
        raise ValueError(f"object selection: radius {cfg.radius} and target_faces {cfg.target_faces} must be >= 0")
    if cfg.box is not None and not np.all(np.asarray(cfg.box[:3]) < np.asarray(cfg.box[3:])):
        raise ValueError(f"object selection: box {cfg.box} must be xmin ymin zmin xmax ymax zmax with min < max")
    if not (cfg.radius > 0 or cfg.box is not None or cfg.remove_ground or cfg.target_faces > 0):
        return mesh
    vertices = np.asarray(mesh.vertices)
    keep = np.ones(len(vertices), dtype=bool)
    if cfg.radius > 0:
        keep &= np.linalg.norm(vertices - geometry.focus, axis=1) <= cfg.radius * geometry.radius
    if cfg.box is not None:
        data = to_data_frame(vertices)
        keep &= np.all((data >= np.asarray(cfg.box[:3])) & (data <= np.asarray(cfg.box[3:])), axis=1)
    mesh = _keep_vertices(mesh, keep)
    if cfg.remove_ground:
        plane = ground_plane(mesh, geometry)
        if plane is not None:
            mesh = _keep_vertices(mesh, standing_on(mesh, plane, geometry.radius))
    mesh = keep_largest_components(mesh, components, min_triangles, seen_by)
    if len(mesh.triangles) == 0:
        raise ValueError("object selection left no triangles (the crop radius/box holds none of the surface)")
    if 0 < cfg.target_faces < len(mesh.triangles):
        mesh = mesh.simplify_quadric_decimation(cfg.target_faces)
        mesh.remove_unreferenced_vertices()
    return mesh
