"""Mesh extraction: streamed rendering + TSDF, depth switch, frames, atomic writes, exports."""

from __future__ import annotations

import gc
import weakref
from pathlib import Path

import numpy as np
import open3d as o3d
import pytest
import torch
from nerfstudio.cameras.cameras import Cameras, CameraType
from nerfstudio.data.dataparsers.nerfstudio_dataparser import NerfstudioDataParserConfig
from PIL import Image

from sugar2d_method.eval.mesh_metrics import compare_meshes
from sugar2d_method.eval.oracle import frame_camera, load_transforms, oracle
from sugar2d_method.frames import FLIP_YZ, to_original_frame
from sugar2d_method.mesh.extract import MeshExtractionConfig, fuse_and_clean, rendered_views, tsdf_settings
from sugar2d_method.mesh.io import mesh_to_original_frame, write_mesh
from sugar2d_method.synth.scene import SynthConfig, write_scene
from tests.helpers import write_pattern_scene


class GTModel:
    """Stands in for a trained model: 'renders' a synthetic scene's exact GT depth and its photo."""

    def __init__(self, scene: Path, meta: dict) -> None:
        self.scene, self.meta = scene, meta
        self.centres = np.array([np.asarray(f["transform_matrix"])[:3, 3] for f in meta["frames"]])

    def get_outputs_for_camera(self, camera: Cameras) -> dict:
        idx = int(np.argmin(np.linalg.norm(self.centres - camera.camera_to_worlds[0, :3, 3].numpy(), axis=1)))
        frame = self.meta["frames"][idx]
        depth = np.load(self.scene / "gt" / "depth" / f"{Path(frame['file_path']).stem}.npy")
        rgb = np.asarray(Image.open(self.scene / frame["file_path"]).convert("RGB"), dtype=np.float32) / 255
        return {"rgb": torch.tensor(rgb), "depth": torch.tensor(depth)[..., None],
                "expected_depth": torch.tensor(depth)[..., None] * 1.5, "accumulation": torch.ones(*depth.shape, 1)}


def scene_cameras(meta: dict) -> Cameras:
    c2ws, Ks = [], []
    for f in meta["frames"]:
        K, c2w_cv = frame_camera(meta, f)
        c2ws.append((c2w_cv @ FLIP_YZ)[:3])
        Ks.append(K)
    Ks = np.array(Ks)
    return Cameras(camera_to_worlds=torch.tensor(np.array(c2ws), dtype=torch.float32), fx=torch.tensor(Ks[:, 0, 0:1]),
                   fy=torch.tensor(Ks[:, 1, 1:2]), cx=torch.tensor(Ks[:, 0, 2:3]), cy=torch.tensor(Ks[:, 1, 2:3]),
                   width=meta["w"], height=meta["h"], camera_type=CameraType.PERSPECTIVE)


@pytest.fixture(scope="module")
def scene(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("extract") / "bunny"
    write_scene(out, SynthConfig(views=16, width=128, height=96))
    return out


def _masks(scene: Path, meta: dict):
    return lambda i: np.asarray(Image.open(scene / meta["frames"][i]["mask_path"])) >= 128


def test_exact_depth_through_the_extraction_path_reproduces_the_oracle(scene):
    meta = load_transforms(scene)
    cameras, model, cfg = scene_cameras(meta), GTModel(scene, meta), MeshExtractionConfig()
    mesh = fuse_and_clean(rendered_views(model, cameras, cfg, _masks(scene, meta)), tsdf_settings(cameras, cfg), cfg)
    expected, _, oracle_mesh = oracle(scene, samples=50000)
    gt = o3d.io.read_triangle_mesh(str(scene / "gt_mesh.ply"))
    ours = compare_meshes(np.asarray(gt.vertices), np.asarray(gt.triangles), np.asarray(mesh.vertices),
                          np.asarray(mesh.triangles), samples=50000)
    # same figures; the cameras went through nerfstudio's float32 Cameras, so a few vertices differ
    assert ours.chamfer == pytest.approx(expected.chamfer, rel=1e-3)
    assert ours.fscore_1 == pytest.approx(expected.fscore_1, abs=1e-3)
    assert len(mesh.triangles) == pytest.approx(len(oracle_mesh.triangles), rel=1e-3)


def test_median_or_expected_depth(scene):
    meta = load_transforms(scene)
    cameras, model = scene_cameras(meta), GTModel(scene, meta)
    med = next(rendered_views(model, cameras, MeshExtractionConfig(depth="median")))[0]
    exp = next(rendered_views(model, cameras, MeshExtractionConfig(depth="expected")))[0]
    hit = med > 0
    np.testing.assert_allclose(exp[hit], 1.5 * med[hit], rtol=1e-6)


def test_views_are_streamed_not_buffered(scene):
    """At most the view being fused is alive: memory does not grow with the number of views."""
    meta = load_transforms(scene)
    cameras, model, cfg = scene_cameras(meta), GTModel(scene, meta), MeshExtractionConfig()
    alive, peak = [], [0]

    def watched():
        for view in rendered_views(model, cameras, cfg):
            gc.collect()
            alive[:] = [r for r in alive if r() is not None]
            peak[0] = max(peak[0], len(alive) + 1)
            alive.append(weakref.ref(view[0]))
            yield view

    fuse_and_clean(watched(), tsdf_settings(cameras, cfg), cfg)
    assert peak[0] <= 2


def test_alpha_and_mask_zero_the_depth(scene):
    meta = load_transforms(scene)
    cameras, model = scene_cameras(meta), GTModel(scene, meta)
    none = lambda i: np.zeros((meta["h"], meta["w"]), bool)  # noqa: E731
    depth = next(rendered_views(model, cameras, MeshExtractionConfig(), none))[0]
    assert not depth.any()
    with pytest.raises(ValueError, match="no view had valid depth"):
        fuse_and_clean(rendered_views(model, cameras, MeshExtractionConfig(), none),
                       tsdf_settings(cameras, MeshExtractionConfig()), MeshExtractionConfig())


def test_frame_round_trip(tmp_path):
    write_pattern_scene(tmp_path, n=4)
    outputs = NerfstudioDataParserConfig(data=tmp_path, load_3D_points=False).setup().get_dataparser_outputs("train")
    meta = load_transforms(tmp_path)
    original = np.array([np.asarray(f["transform_matrix"])[:3, 3] for f in meta["frames"]])
    normalized = outputs.cameras.camera_to_worlds[:, :3, 3].numpy()
    assert np.abs(normalized - original[: len(normalized)]).max() > 0.1  # nerfstudio did move them
    back = to_original_frame(normalized, outputs.dataparser_transform.numpy(), float(outputs.dataparser_scale))
    np.testing.assert_allclose(back, original[: len(normalized)], atol=1e-5)
    mesh = o3d.geometry.TriangleMesh.create_tetrahedron()
    mesh.compute_vertex_normals()
    moved = mesh_to_original_frame(mesh, outputs.dataparser_transform.numpy(), float(outputs.dataparser_scale))
    np.testing.assert_allclose(np.linalg.norm(np.asarray(moved.vertex_normals), axis=1), 1.0, atol=1e-6)


def test_write_mesh_is_atomic_and_checked(tmp_path):
    mesh = o3d.geometry.TriangleMesh.create_tetrahedron()
    write_mesh(mesh, tmp_path / "m.obj")
    write_mesh(mesh, tmp_path / "m.ply")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.obj", "m.ply"]
    assert len(o3d.io.read_triangle_mesh(str(tmp_path / "m.obj")).triangles) == 4
    with pytest.raises(ValueError, match="must end in .ply or .obj"):
        write_mesh(mesh, tmp_path / "m.stl")
    with pytest.raises(ValueError, match="empty mesh"):
        write_mesh(o3d.geometry.TriangleMesh(), tmp_path / "e.ply")
    assert not (tmp_path / "e.ply").exists()


def test_masks_follow_the_render_resolution():
    from types import SimpleNamespace

    from sugar2d_method.mesh.extract import pipeline_mask_getter

    mask = torch.zeros(3, 4, 1, dtype=torch.bool)
    mask[1:, 2:] = True
    pipeline = SimpleNamespace(datamanager=SimpleNamespace(cached_train=[{"mask": mask}]))
    cameras = Cameras(camera_to_worlds=torch.eye(4)[None, :3], fx=4.0, fy=4.0, cx=2.0, cy=1.5, width=4, height=3)
    np.testing.assert_array_equal(pipeline_mask_getter(pipeline, cameras)(0), mask[..., 0].numpy())
    cameras.rescale_output_resolution(2.0)
    big = pipeline_mask_getter(pipeline, cameras)(0)
    assert big.shape == (6, 8) and big[2:, 4:].all() and not big[:2].any() and not big[:, :4].any()


def test_object_selection_on_an_unmasked_scene_with_a_ground(tmp_path):
    from sugar2d_method.eval.object_crop import ObjectRegion
    from sugar2d_method.mesh.extract import opencv_c2ws
    from sugar2d_method.mesh.object_select import CaptureGeometry, ObjectSelectConfig

    scene = tmp_path / "plane"
    write_scene(scene, SynthConfig(views=16, width=128, height=96, background="plane", masks="written"))
    meta = load_transforms(scene)
    cameras, model = scene_cameras(meta), GTModel(scene, meta)
    region = ObjectRegion.from_meta(meta)
    geometry = CaptureGeometry.from_cameras(opencv_c2ws(cameras))
    full_cfg = MeshExtractionConfig()
    full = fuse_and_clean(rendered_views(model, cameras, full_cfg), tsdf_settings(cameras, full_cfg), full_cfg, geometry)
    cfg = MeshExtractionConfig(select=ObjectSelectConfig(radius=1.0, remove_ground=True, target_faces=20000))
    obj = fuse_and_clean(rendered_views(model, cameras, cfg), tsdf_settings(cameras, cfg), cfg, geometry)
    v = np.asarray(obj.vertices)
    assert len(full.triangles) > 3 * len(obj.triangles) and len(obj.triangles) <= 20000
    assert v[:, 1].min() > region.ground_y and np.all(v <= region.box_max + 0.05)  # the object, without its ground
    gt = o3d.io.read_triangle_mesh(str(scene / "gt_mesh.ply"))
    m = compare_meshes(np.asarray(gt.vertices), np.asarray(gt.triangles), v, np.asarray(obj.triangles), samples=50000)
    assert m.precision_1 > 0.99 and m.fscore_1 > 0.85


def test_keep_seen_hands_the_fused_views_cameras_to_the_cleanup(scene, monkeypatch):
    import sugar2d_method.mesh.extract as extract

    meta = load_transforms(scene)
    cameras, model = scene_cameras(meta), GTModel(scene, meta)
    given = []
    real = extract.keep_largest_components
    monkeypatch.setattr(extract, "keep_largest_components",
                        lambda mesh, count, min_triangles, seen_by=None: given.append(seen_by) or real(mesh, count, min_triangles, seen_by))
    for keep_seen in (None, True):
        cfg = MeshExtractionConfig(keep_seen=keep_seen)
        mesh = fuse_and_clean(rendered_views(model, cameras, cfg), tsdf_settings(cameras, cfg), cfg)
        assert len(mesh.triangles) > 1000
    assert given[0] is None and len(given[1].cameras) == len(meta["frames"]) and given[1].floor > 0
    K, w2c, h, w = given[1].cameras[3]
    assert (h, w) == (meta["h"], meta["w"]) and K[0, 0] == pytest.approx(meta["fl_x"])
    np.testing.assert_allclose(np.linalg.inv(w2c), frame_camera(meta, meta["frames"][3])[1], atol=1e-5)
