"""`sugar2d-process-data`: pycolmap SfM on rendered views with known cameras, and bad inputs."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import open3d as o3d
import pytest
from PIL import Image

from sugar2d_method.data.process_data import process_data
from sugar2d_method.eval.alignment import apply_sim3, umeyama
from sugar2d_method.frames import FLIP_YZ
from sugar2d_method.synth.scene import SynthConfig, write_scene

BIN = Path(sys.executable).parent


@pytest.fixture(scope="module")
def rendered(tmp_path_factory) -> Path:
    scene = tmp_path_factory.mktemp("synth") / "scene"
    write_scene(scene, SynthConfig(views=16, width=480, height=360, background="plane", texture="coffee"))
    return scene


def _centres(meta: dict) -> dict:
    return {Path(f["file_path"]).name: np.asarray(f["transform_matrix"])[:3, 3] for f in meta["frames"]}


def test_umeyama_recovers_a_similarity():
    rng = np.random.default_rng(0)
    src = rng.normal(size=(20, 3))
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    R = q * np.sign(np.linalg.det(q))
    dst = 2.5 * src @ R.T + np.array([1.0, -2.0, 0.5])
    s, R2, t = umeyama(src, dst)
    assert s == pytest.approx(2.5)
    np.testing.assert_allclose(apply_sim3(s, R2, t, src), dst, atol=1e-9)


@pytest.mark.slow
def test_rendered_views_register_and_match_the_true_cameras(rendered, tmp_path):
    out = tmp_path / "scene"
    res = subprocess.run([str(BIN / "sugar2d-process-data"), "--images", str(rendered / "images"), "--output-dir",
                          str(out), "--masks", str(rendered / "masks")], capture_output=True, text=True, timeout=900)
    assert res.returncode == 0, res.stderr[-2000:]
    assert "[3/3] incremental mapping" in res.stdout and "16/16 images registered" in res.stdout
    summary = json.loads((out / "sfm_summary.json").read_text())
    assert summary["registered"] == 16 and summary["mean_reprojection_error_px"] < 1.0
    assert isinstance(summary["suspect_cameras"], dict)  # per-camera checks ran (sfm_checks; warnings in stdout)
    gt, est = _centres(json.loads((rendered / "transforms.json").read_text())), _centres(json.loads((out / "transforms.json").read_text()))
    names = sorted(gt)
    s, R, t = umeyama(np.array([est[n] for n in names]), np.array([gt[n] for n in names]))
    err = np.linalg.norm(apply_sim3(s, R, t, np.array([est[n] for n in names])) - np.array([gt[n] for n in names]), axis=1)
    size = np.ptp(np.array([gt[n] for n in names]), axis=0).max()
    assert err.max() < 0.01 * size
    # the scene loads in nerfstudio with its points; masks sit on the undistorted images
    from nerfstudio.data.dataparsers.nerfstudio_dataparser import NerfstudioDataParserConfig

    outputs = NerfstudioDataParserConfig(data=out, load_3D_points=True).setup().get_dataparser_outputs("train")
    assert len(outputs.metadata["points3D_xyz"]) == summary["points"] > 100
    frame = json.loads((out / "transforms.json").read_text())["frames"][0]
    meta = json.loads((out / "transforms.json").read_text())
    image = Image.open(out / frame["file_path"])
    mask = np.asarray(Image.open(out / frame["mask_path"]))
    assert mask.shape == (image.height, image.width) and set(np.unique(mask)) <= {0, 255}
    # the recovered camera sees the object where the mask says it is (object centre at the origin)
    c2w = np.asarray(frame["transform_matrix"]) @ FLIP_YZ
    centre = apply_sim3(*umeyama(np.array([gt[n] for n in names]), np.array([est[n] for n in names])), np.zeros(3))
    cam = np.linalg.inv(c2w) @ np.append(centre, 1.0)
    u, v = meta["fl_x"] * cam[0] / cam[2] + meta["cx"], meta["fl_y"] * cam[1] / cam[2] + meta["cy"]
    assert mask[int(v), int(u)] == 255


def test_synth_with_pycolmap_points_and_poses(tmp_path):
    scene = tmp_path / "scene"
    write_scene(scene, SynthConfig(views=12, width=480, height=360, background="plane", texture="coffee", sfm="pycolmap",
                                   poses="sfm"))
    meta = json.loads((scene / "transforms.json").read_text())
    info = meta["sugar2d_synth"]["sfm_result"]
    assert info["registered"] == 12 and info["camera_center_error_max"] < 0.03  # cameras at distance 3
    for frame in meta["frames"]:  # SfM's cameras in the GT frame, the true ones kept for evaluation
        sfm, true = np.array(frame["transform_matrix"]), np.array(frame["gt_transform_matrix"])
        assert 0 < np.linalg.norm(sfm[:3, 3] - true[:3, 3]) < 0.03
        assert np.abs(sfm[:3, :3] - true[:3, :3]).max() < 0.02 and abs(frame["fl_x"] / meta["fl_x"] - 1) < 0.02
    pts = np.asarray(o3d.io.read_point_cloud(str(scene / "sparse_pc.ply")).points)
    obj = pts[pts[:, 2] > -0.9]  # above the ground plane (at the object's lowest point)
    mesh = o3d.io.read_triangle_mesh(str(scene / "gt_mesh.ply"))
    rc = o3d.t.geometry.RaycastingScene()
    rc.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
    d = rc.compute_distance(o3d.core.Tensor(obj.astype(np.float32))).numpy()
    assert len(obj) > 50 and np.median(d) < 0.01


def test_bad_inputs(tmp_path):
    imgs = tmp_path / "imgs"
    imgs.mkdir()
    for i in range(2):
        Image.fromarray(np.zeros((20, 20, 3), np.uint8)).save(imgs / f"{i}.png")
    with pytest.raises(ValueError, match="has 2 image\\(s\\); structure from motion needs at least 3"):
        process_data(imgs, tmp_path / "out")
    (imgs / "2.png").write_bytes(b"not a png")
    with pytest.raises(ValueError, match="unreadable image\\(s\\): 2.png"):
        process_data(imgs, tmp_path / "out")
    rng = np.random.default_rng(0)
    for i in range(3):
        Image.fromarray(rng.integers(0, 255, (64, 64, 3), dtype=np.uint8)).save(imgs / f"{i}.png")
    (tmp_path / "masks").mkdir()
    with pytest.raises(ValueError, match="--masks: no mask for image 0.png"):
        process_data(imgs, tmp_path / "out", masks=tmp_path / "masks")
    with pytest.raises(ValueError, match="no initial image pair found"):
        process_data(imgs, tmp_path / "out")
    (tmp_path / "busy").mkdir()
    (tmp_path / "busy" / "x").write_text("x")
    with pytest.raises(ValueError, match="exists and is not an empty folder"):
        process_data(imgs, tmp_path / "busy")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["busy", "imgs", "masks"]  # nothing half-written
