"""The DTU Chamfer protocol as used by 2DGS (`scripts/eval_dtu/`: `evaluate_single_scene.py`, `eval.py`).

1. Cull the mesh (in the normalised IDR frame of `cameras.npz`): project vertices into every view
   (P = world_mat @ scale_mat), sample the binary mask dilated by a disk of radius 24 px at the
   nearest pixel (image size of the masks, 1600x1200 for DTU); a vertex outside the image counts as
   inside the mask; keep vertices inside in all views and faces with all three kept.
2. Map to DTU world coordinates: v * scale_mat[0,0] + scale_mat[:3,3] (mm).
3. Sample the mesh: its vertices plus a barycentric grid per triangle at density 0.2 mm; shuffle;
   greedy radius-0.2 down-sampling.
4. Accuracy: points inside BB (-60, +120 mm margins) and the ObsMask -> nearest GT (stl) point,
   mean of distances < 20. Completeness: GT points above the ground plane -> nearest in-BB mesh
   point, mean of distances < 20. CD = (accuracy + completeness) / 2.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import open3d as o3d
from PIL import Image
from scipy import ndimage
from scipy.spatial import cKDTree

DENSITY = 0.2  # mm, down-sampling radius and triangle sampling step
PATCH = 60  # mm, bounding-box margin
MAX_DIST = 20  # mm, distances beyond are outliers
MASK_DILATION = 24  # px, disk radius of the mask dilation


@dataclass
class DTUResult:
    accuracy: float  # mm, mesh -> GT points (mean_d2s)
    completeness: float  # mm, GT points -> mesh (mean_s2d)
    chamfer: float  # mm
    kept_vertices: int  # after culling
    samples: int  # mesh samples after down-sampling


def decompose_projection(P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """K [3,3] and camera-to-world [4,4] of a 3x4 projection matrix (IDR `load_K_Rt_from_P`)."""
    import cv2

    out = cv2.decomposeProjectionMatrix(P[:3, :4])
    K, R, t = out[0], out[1], out[2]
    K = K / K[2, 2]
    c2w = np.eye(4)
    c2w[:3, :3] = R.T
    c2w[:3, 3] = (t[:3] / t[3])[:, 0]
    return K, c2w


def disk(radius: int) -> np.ndarray:
    y, x = np.mgrid[-radius : radius + 1, -radius : radius + 1]
    return x * x + y * y <= radius * radius


def cull_mesh(vertices: np.ndarray, faces: np.ndarray, cameras: dict, masks: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Keep the faces whose vertices project inside the dilated mask (or off-image) in every view."""
    keep = np.ones(len(vertices), dtype=bool)
    hom = np.concatenate([vertices, np.ones((len(vertices), 1))], 1)
    for i, mask in enumerate(masks):
        P = cameras[f"world_mat_{i}"] @ cameras[f"scale_mat_{i}"]
        K, c2w = decompose_projection(P)
        cam = (hom @ np.linalg.inv(c2w).T)[:, :3]
        pix = cam @ K.T
        z = pix[:, 2]
        u, v = pix[:, 0] / z, pix[:, 1] / z
        h, w = mask.shape
        inside = (u >= 0) & (u <= w - 1) & (v >= 0) & (v <= h - 1) & (z > 0)
        dilated = ndimage.binary_dilation(mask, structure=disk(MASK_DILATION))
        sampled = np.ones(len(vertices), dtype=bool)
        ui, vi = np.round(u[inside]).astype(int), np.round(v[inside]).astype(int)
        sampled[inside] = dilated[vi, ui]
        keep &= sampled
    kept_faces = faces[keep[faces].all(1)]
    used = np.unique(kept_faces)
    remap = -np.ones(len(vertices), dtype=np.int64)
    remap[used] = np.arange(len(used))
    return vertices[used], remap[kept_faces]


def sample_mesh_dtu(vertices: np.ndarray, faces: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Vertices plus a barycentric grid on every triangle (DTUeval-python), shuffled, then greedily
    down-sampled so that no two points are closer than DENSITY."""
    tri = vertices[faces]
    v1, v2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    l1, l2 = np.linalg.norm(v1, axis=1), np.linalg.norm(v2, axis=1)
    area2 = np.linalg.norm(np.cross(v1, v2), axis=1)
    ok = area2 > 0
    thr = DENSITY * np.sqrt(l1[ok] * l2[ok] / area2[ok])
    n1, n2 = np.floor(l1[ok] / thr), np.floor(l2[ok] / thr)
    pts = [vertices]
    for a, b, e1, e2, o in zip(n1, n2, v1[ok], v2[ok], tri[ok, 0]):
        c = np.stack(np.meshgrid(np.arange(a + 1), np.arange(b + 1), indexing="ij"), -1).reshape(-1, 2) + 0.5
        c = c / np.maximum([a, b], 1e-7)
        c = c[c.sum(1) < 1]
        pts.append(o + c[:, :1] * e1 + c[:, 1:] * e2)
    data = np.concatenate(pts)
    data = data[rng.permutation(len(data))]
    neighbours = cKDTree(data).query_ball_point(data, r=DENSITY)
    keep = np.ones(len(data), dtype=bool)
    for i, idx in enumerate(neighbours):
        if keep[i]:
            keep[idx] = False
            keep[i] = True
    return data[keep]


def chamfer_dtu(data: np.ndarray, stl: np.ndarray, obs_mask: np.ndarray, bb: np.ndarray, res: float, plane: np.ndarray) -> tuple[float, float]:
    """(mean_d2s, mean_s2d) of mesh samples `data` vs GT points `stl`, both in DTU mm."""
    inbound = ((data >= bb[0] - PATCH) & (data < bb[1] + 2 * PATCH)).all(1)
    data_in = data[inbound]
    grid = np.around((data_in - bb[0]) / res).astype(np.int64)
    grid_ok = ((grid >= 0) & (grid < np.array(obs_mask.shape))).all(1)
    in_obs = np.zeros(len(data_in), dtype=bool)
    g = grid[grid_ok]
    in_obs[grid_ok] = obs_mask[g[:, 0], g[:, 1], g[:, 2]].astype(bool)
    data_obs = data_in[in_obs]
    if len(data_obs) == 0 or len(data_in) == 0:
        raise ValueError("DTU evaluation: no mesh point lies inside the scan's bounding box / observation mask")
    d2s = cKDTree(stl).query(data_obs)[0]
    above = np.concatenate([stl, np.ones((len(stl), 1))], 1) @ plane.reshape(4) > 0
    s2d = cKDTree(data_in).query(stl[above])[0]
    return float(d2s[d2s < MAX_DIST].mean()), float(s2d[s2d < MAX_DIST].mean())


def load_masks(mask_dir: Path, n: int) -> list[np.ndarray]:
    files = sorted(p for p in Path(mask_dir).iterdir() if p.suffix.lower() in (".png", ".jpg"))
    if len(files) != n:
        raise ValueError(f"--masks: {mask_dir} holds {len(files)} mask images, cameras.npz has {n} views")
    return [np.asarray(Image.open(f).convert("L")) > 0 for f in files]


def evaluate_dtu(scan: int, mesh_path: Path, dtu_root: Path, mask_dir: Path, cameras_path: Path, seed: int = 0) -> DTUResult:
    """Run the whole protocol; file layout as the DTU download (`ObsMask/`, `Points/stl/`)."""
    from scipy.io import loadmat

    obs_file = Path(dtu_root) / "ObsMask" / f"ObsMask{scan}_10.mat"
    plane_file = Path(dtu_root) / "ObsMask" / f"Plane{scan}.mat"
    stl_file = Path(dtu_root) / "Points" / "stl" / f"stl{scan:03d}_total.ply"
    for f, what in ((obs_file, "--dtu-root"), (plane_file, "--dtu-root"), (stl_file, "--dtu-root"), (cameras_path, "--cameras"), (mesh_path, "--mesh")):
        if not Path(f).is_file():
            raise ValueError(f"{what}: missing {f}")
    cameras = dict(np.load(cameras_path))
    n = len([k for k in cameras if k.startswith("world_mat_") and not k.startswith("world_mat_inv")])
    if n == 0:
        raise ValueError(f"--cameras: {cameras_path} has no world_mat_<i> entries")
    mesh = o3d.io.read_triangle_mesh(str(mesh_path))
    if len(mesh.triangles) == 0:
        raise ValueError(f"--mesh: {mesh_path} has no triangles")
    v, f = cull_mesh(np.asarray(mesh.vertices), np.asarray(mesh.triangles), cameras, load_masks(mask_dir, n))
    if len(f) == 0:
        raise ValueError("DTU culling removed every face: the mesh is not in the cameras' normalised frame or outside the masks")
    scale = cameras["scale_mat_0"]
    v_world = v * scale[0, 0] + scale[:3, 3]
    data = sample_mesh_dtu(v_world, f, np.random.default_rng(seed))
    obs = loadmat(obs_file)
    stl = np.asarray(o3d.io.read_point_cloud(str(stl_file)).points)
    acc, comp = chamfer_dtu(data, stl, obs["ObsMask"], np.asarray(obs["BB"], dtype=np.float64),
                            float(np.asarray(obs["Res"]).squeeze()), np.asarray(loadmat(plane_file)["P"], dtype=np.float64))
    return DTUResult(accuracy=acc, completeness=comp, chamfer=(acc + comp) / 2, kept_vertices=len(v), samples=len(data))
