"""The binning helpers of benchmarks/diag_offset_bins.py: the GT mean curvature (sign and scale) and
the grazing-view count."""

import json

import numpy as np
import pytest

from tests.helpers import benchmark_script

o3d = pytest.importorskip("open3d")
diag = benchmark_script("diag_offset_bins")


def _sphere(radius: float) -> tuple[np.ndarray, np.ndarray]:
    mesh = o3d.geometry.TriangleMesh.create_sphere(radius=radius, resolution=80)
    return np.asarray(mesh.vertices), np.asarray(mesh.triangles)


def test_mean_curvature_of_a_sphere_and_a_plane():
    v, f = _sphere(2.0)
    dirs = np.random.default_rng(0).normal(size=(50, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    h = diag.gt_curvature(v, f, 2.0 * dirs, radius=0.3)
    assert np.median(h) == pytest.approx(0.5, rel=0.08)  # 1/R
    inside_out = diag.gt_curvature(v, f[:, ::-1], 2.0 * dirs, radius=0.3)
    assert np.median(inside_out) == pytest.approx(-0.5, rel=0.08)  # seen from inside: concave
    plane_v = np.array([[-5, -5, 0], [5, -5, 0], [5, 5, 0], [-5, 5, 0]], float)
    plane_f = np.array([[0, 1, 2], [0, 2, 3]])
    flat = diag.gt_curvature(plane_v, plane_f, np.zeros((5, 3)), radius=0.5)
    assert np.abs(flat).max() < 1e-9


def test_grazing_counts(tmp_path):
    # one camera at z = -4 looking along +z at a wall z = 0 (depth 4 everywhere)
    (tmp_path / "gt").mkdir()
    np.save(tmp_path / "gt" / "f0.npy", np.full((40, 40), 4.0, np.float32))
    frame = {"file_path": "images/f0.png", "transform_matrix": np.diag([1.0, -1, -1, 1]).tolist()}  # OpenGL c2w
    frame["transform_matrix"][2][3] = -4.0
    meta = {"fl_x": 20.0, "fl_y": 20.0, "cx": 20.0, "cy": 20.0, "w": 40, "h": 40, "frames": [frame],
            "sugar2d_synth": {"gt_depth_dir": "gt"}}
    (tmp_path / "transforms.json").write_text(json.dumps(meta))
    points = np.zeros((3, 3))
    normals = np.array([[0, 0, -1.0], [1.0, 0, 0], [np.sqrt(0.5), 0, -np.sqrt(0.5)]])  # facing, edge-on, 45 degrees
    assert diag.grazing_counts(tmp_path, points, normals, tolerance=0.01).tolist() == [0, 1, 0]
