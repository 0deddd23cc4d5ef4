"""The DTU protocol on a synthetic stand-in with DTU's file layout and closed-form answers."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import open3d as o3d
import pytest
from PIL import Image
from scipy.io import savemat

from sugar2d_method.eval.dtu import cull_mesh, evaluate_dtu
from tests.helpers import grid_plane

W, H = 160, 120
SCALE = 20.0  # normalised -> DTU mm
OFFSET = np.array([20.0, 20.0, 0.0])


def scale_mat() -> np.ndarray:
    s = np.eye(4)
    s[:3, :3] *= SCALE
    s[:3, 3] = OFFSET
    return s


def world_mat(cam_pos: np.ndarray) -> np.ndarray:
    """world_mat (DTU mm -> pixels) of a camera at `cam_pos` (normalised frame) looking down -z."""
    K = np.array([[100.0, 0, W / 2], [0, 100.0, H / 2], [0, 0, 1]])
    R = np.diag([1.0, -1.0, -1.0])  # camera z = world -z
    t = -R @ cam_pos
    P_norm = np.eye(4)
    P_norm[:3, :4] = K @ np.concatenate([R, t[:, None]], 1)
    return P_norm @ np.linalg.inv(scale_mat())


@pytest.fixture()
def standin(tmp_path: Path) -> Path:
    """scan 1: GT points on the plane z = 0 mm over [0,40]^2 mm, full masks, ObsMask everywhere."""
    root = tmp_path
    (root / "ObsMask").mkdir()
    (root / "Points" / "stl").mkdir(parents=True)
    (root / "scan1" / "mask").mkdir(parents=True)
    g = np.arange(0, 40.0001, 0.1)
    stl = np.array([[x, y, 0.0] for x in g for y in g])
    o3d.io.write_point_cloud(str(root / "Points" / "stl" / "stl001_total.ply"), o3d.geometry.PointCloud(o3d.utility.Vector3dVector(stl)))
    savemat(root / "ObsMask" / "ObsMask1_10.mat", {"ObsMask": np.ones((61, 61, 61), dtype=np.uint8),
                                                    "BB": np.array([[-10.0, -10.0, -10.0], [50.0, 50.0, 50.0]]), "Res": np.array([[1.0]])})
    savemat(root / "ObsMask" / "Plane1.mat", {"P": np.array([[0.0], [0.0], [1.0], [1.0]])})
    cams = {}
    for i, pos in enumerate([np.array([0.0, 0.0, 3.0]), np.array([0.2, -0.1, 3.2])]):
        cams[f"world_mat_{i}"] = world_mat(pos)
        cams[f"scale_mat_{i}"] = scale_mat()
        Image.fromarray(np.full((H, W), 255, np.uint8)).save(root / "scan1" / "mask" / f"{i:03d}.png")
    np.savez(root / "scan1" / "cameras.npz", **cams)
    return root


def write_mesh(path: Path, v: np.ndarray, f: np.ndarray) -> Path:
    o3d.io.write_triangle_mesh(str(path), o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(v), o3d.utility.Vector3iVector(f)))
    return path


def test_plane_shifted_by_one_millimetre(standin):
    v, f = grid_plane(40, 1.0 / SCALE, -1.0, 1.0)  # 1 mm above the GT plane in DTU units
    mesh = write_mesh(standin / "mesh.ply", v, f)
    r = evaluate_dtu(1, mesh, standin, standin / "scan1" / "mask", standin / "scan1" / "cameras.npz")
    assert r.accuracy == pytest.approx(1.0, abs=0.01)
    assert r.completeness == pytest.approx(1.0, abs=0.01)
    assert r.chamfer == pytest.approx(1.0, abs=0.01)
    assert r.kept_vertices == len(v)


def test_exact_mesh_scores_near_zero_and_outliers_beyond_20mm_are_ignored(standin):
    v, f = grid_plane(40, 0.0, -1.0, 1.0)
    far_v, far_f = grid_plane(2, 30.0 / SCALE, -1.0, 1.0)  # a small sheet 30 mm above, inside the ObsMask: beyond MAX_DIST
    far_v[:, :2] *= 0.2
    mesh = write_mesh(standin / "mesh.ply", np.concatenate([v, far_v]), np.concatenate([f, far_f + len(v)]))
    r = evaluate_dtu(1, mesh, standin, standin / "scan1" / "mask", standin / "scan1" / "cameras.npz")
    assert r.accuracy < 0.05 and r.completeness < 0.12


def test_culling_drops_vertices_outside_the_dilated_masks(standin):
    cams = dict(np.load(standin / "scan1" / "cameras.npz"))
    masks = [np.ones((H, W), bool), np.ones((H, W), bool)]
    masks[0][:, : W // 2] = False
    v, f = grid_plane(40, 0.0, -1.0, 1.0)
    kv, kf = cull_mesh(v, f, cams, masks)
    # camera 0 at (0,0,3), f=100: u = 80 + 100 x / 3 (always on-image here); the mask is empty left of
    # column 80 and the 24 px dilation brings it to column 56
    u = W / 2 + 100 * v[:, 0] / 3
    expected = np.round(u) >= W // 2 - 24
    expected_faces = f[expected[f].all(1)]
    assert len(kf) == len(expected_faces) and len(kv) == len(np.unique(expected_faces))
    assert 0 < len(kf) < len(f)
    assert kv[:, 0].min() == pytest.approx(v[expected, 0].min())


def test_cli_and_missing_files(standin, tmp_path):
    v, f = grid_plane(20, 1.0 / SCALE, -1.0, 1.0)
    mesh = write_mesh(standin / "mesh.ply", v, f)
    exe = str(Path(sys.executable).parent / "sugar2d-eval")
    args = [exe, "dtu", "--scan", "1", "--mesh", str(mesh), "--dtu-root", str(standin), "--masks", str(standin / "scan1" / "mask"),
            "--cameras", str(standin / "scan1" / "cameras.npz")]
    out = subprocess.run(args + ["--json", "-"], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout)["chamfer"] == pytest.approx(1.0, abs=0.02)
    bad = subprocess.run([a if a != "1" else "2" for a in args], capture_output=True, text=True)
    assert bad.returncode == 2 and "ObsMask2_10.mat" in bad.stderr

