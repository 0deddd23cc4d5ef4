"""sugar2d-synth: deterministic scenes whose images, depth, masks and cameras agree with the GT mesh."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import open3d as o3d
import pytest
import trimesh
from PIL import Image

from sugar2d_method.eval.oracle import frame_camera
from sugar2d_method.synth.meshes import load_gt_mesh
from sugar2d_method.synth.scene import SynthConfig, write_scene

SMALL = dict(views=6, width=64, height=48, sparse_points_per_view=40)


@pytest.fixture(scope="module")
def scene(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("synth") / "bunny"
    write_scene(out, SynthConfig(**SMALL))
    return out


def test_layout_and_transforms(scene):
    meta = json.loads((scene / "transforms.json").read_text())
    assert len(meta["frames"]) == 6 and meta["w"] == 64 and meta["h"] == 48
    for f in meta["frames"]:
        assert (scene / f["file_path"]).is_file() and (scene / f["mask_path"]).is_file()
        stem = Path(f["file_path"]).stem
        assert np.load(scene / "gt" / "depth" / f"{stem}.npy").shape == (48, 64)
        assert np.load(scene / "gt" / "normal" / f"{stem}.npy").shape == (48, 64, 3)
    pc = o3d.io.read_point_cloud(str(scene / meta["ply_file_path"]))
    assert len(pc.points) > 100 and pc.has_colors()
    assert len(o3d.io.read_triangle_mesh(str(scene / "gt_mesh.ply")).triangles) > 1000


def test_same_seed_same_bytes_other_seed_differs(tmp_path, scene):
    write_scene(tmp_path / "again", SynthConfig(**SMALL))
    files = sorted(p.relative_to(scene) for p in scene.rglob("*") if p.is_file())
    assert files == sorted(p.relative_to(tmp_path / "again") for p in (tmp_path / "again").rglob("*") if p.is_file())
    for rel in files:
        assert (scene / rel).read_bytes() == (tmp_path / "again" / rel).read_bytes(), rel
    write_scene(tmp_path / "other", SynthConfig(**SMALL, seed=1))
    assert (tmp_path / "other" / "transforms.json").read_bytes() != (scene / "transforms.json").read_bytes()


def _pixels_rays(meta, frame, rows, cols):
    K, c2w = frame_camera(meta, frame)
    d_cam = np.stack([(cols + 0.5 - K[0, 2]) / K[0, 0], (rows + 0.5 - K[1, 2]) / K[1, 1], np.ones(len(rows))], -1)
    return c2w[:3, 3], d_cam @ c2w[:3, :3].T


def test_depth_equals_ray_distance_to_gt_mesh(scene):
    """Independent check with trimesh's ray caster on the source mesh, through transforms.json cameras."""
    meta = json.loads((scene / "transforms.json").read_text())
    gt = load_gt_mesh("bunny")
    tm = trimesh.Trimesh(gt.vertices, gt.faces, process=False)
    rng = np.random.default_rng(0)
    checked = 0
    for frame in meta["frames"][:3]:
        depth = np.load(scene / "gt" / "depth" / f"{Path(frame['file_path']).stem}.npy")
        rows, cols = np.nonzero(depth > 0)
        pick = rng.choice(len(rows), 30, replace=False)
        origin, dirs = _pixels_rays(meta, frame, rows[pick], cols[pick])
        locs, ray_idx, _ = tm.ray.intersects_location(np.repeat(origin[None], len(pick), 0), dirs, multiple_hits=True)
        for k in range(len(pick)):
            hits = locs[ray_idx == k]
            assert len(hits) > 0
            z = np.min((hits - origin) @ dirs[k] / (dirs[k] @ dirs[k]))  # ray parameter = z-depth (camera z of dir is 1)
            assert depth[rows[pick[k]], cols[pick[k]]] == pytest.approx(z, rel=1e-5, abs=1e-5)
            checked += 1
    assert checked == 90


def test_mask_pixels_back_project_onto_gt_surface(scene):
    meta = json.loads((scene / "transforms.json").read_text())
    gt = o3d.io.read_triangle_mesh(str(scene / "gt_mesh.ply"))
    rc = o3d.t.geometry.RaycastingScene()
    rc.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(gt))
    for frame in meta["frames"]:
        mask = np.asarray(Image.open(scene / frame["mask_path"])) > 127
        depth = np.load(scene / "gt" / "depth" / f"{Path(frame['file_path']).stem}.npy")
        assert mask.sum() > 50
        rows, cols = np.nonzero(mask)
        origin, dirs = _pixels_rays(meta, frame, rows, cols)
        pts = origin + dirs * depth[rows, cols, None]
        dist = rc.compute_distance(o3d.core.Tensor(pts.astype(np.float32))).numpy()
        assert np.quantile(dist, 0.99) < 1e-4


def test_gt_normals_face_the_camera(scene):
    meta = json.loads((scene / "transforms.json").read_text())
    frame = meta["frames"][0]
    n = np.load(scene / "gt" / "normal" / f"{Path(frame['file_path']).stem}.npy")
    depth = np.load(scene / "gt" / "depth" / f"{Path(frame['file_path']).stem}.npy")
    rows, cols = np.nonzero(depth > 0)
    _, dirs = _pixels_rays(meta, frame, rows, cols)
    assert ((n[rows, cols] * dirs).sum(-1) <= 0).all()
    assert np.allclose(np.linalg.norm(n[rows, cols], axis=-1), 1, atol=1e-5)


def test_scene_loads_in_nerfstudio_dataparser(scene):
    from nerfstudio.data.dataparsers.nerfstudio_dataparser import NerfstudioDataParserConfig

    out = NerfstudioDataParserConfig(data=scene, load_3D_points=True, eval_mode="all").setup().get_dataparser_outputs("train")
    assert len(out.image_filenames) == 6 and out.mask_filenames is not None
    assert "points3D_xyz" in out.metadata


def test_plane_background_renders_more_pixels(tmp_path, scene):
    write_scene(tmp_path / "plane", SynthConfig(**SMALL, background="plane"))
    d_plane = np.load(tmp_path / "plane" / "gt" / "depth" / "frame_00000.npy")
    d_none = np.load(scene / "gt" / "depth" / "frame_00000.npy")
    m_plane = np.asarray(Image.open(tmp_path / "plane" / "masks" / "frame_00000.png"))
    m_none = np.asarray(Image.open(scene / "masks" / "frame_00000.png"))
    assert (d_plane > 0).sum() > (d_none > 0).sum()
    assert (m_plane == m_none).all()  # the mask is the object only


def test_bad_inputs_leave_nothing_behind(tmp_path, scene):
    with pytest.raises(ValueError, match="--mesh: unknown mesh 'teapot'"):
        write_scene(tmp_path / "a", SynthConfig(**SMALL, mesh="teapot"))
    bad = tmp_path / "bad.obj"
    bad.write_text("this is not a mesh\n")
    with pytest.raises(ValueError, match="--mesh: .*bad.obj"):
        write_scene(tmp_path / "b", SynthConfig(**SMALL, mesh=str(bad)))
    with pytest.raises(ValueError, match="exists and is not an empty folder"):
        write_scene(scene, SynthConfig(**SMALL))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.obj"]


def test_cli_error_is_one_line(tmp_path):
    out = subprocess.run([str(Path(sys.executable).parent / "sugar2d-synth"), str(tmp_path / "x"), "--mesh", "teapot"],
                         capture_output=True, text=True)
    assert out.returncode == 2
    assert out.stderr.strip().splitlines() == ["sugar2d-synth: error: --mesh: unknown mesh 'teapot'; bundled meshes are "
                                               "bunny, bunny-hires, cow, airplane, bone (or give a file path)"]
