"""Stage 2 trains on the same background as stage 1: fixed, or a random colour per step shared by
the render and the target (composited by the scene mask); its `antialiased` and `layer_tolerance_px`
switches reach the renderer."""

from __future__ import annotations

import numpy as np
import open3d as o3d
import torch
from nerfstudio.cameras.cameras import Cameras, CameraType
from nerfstudio.data.scene_box import SceneBox

from sugar2d_method.refine.model import RefineModelConfig
from tests.helpers import grid_plane, look_at_c2w_gl

W, H = 24, 18


def _model(tmp_path, mode: str, **overrides):
    v, f = grid_plane(6, 0.0, -0.5, 0.5)
    mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(v), o3d.utility.Vector3iVector(f))
    mesh.vertex_colors = o3d.utility.Vector3dVector(np.full((len(v), 3), 0.6))
    path = tmp_path / "mesh.ply"
    o3d.io.write_triangle_mesh(str(path), mesh)
    meta = {"dataparser_transform": np.eye(4)[:3], "dataparser_scale": 1.0, "camera_centers": np.array([[0.0, 0.0, 3.0]])}
    return RefineModelConfig(mesh=path, background_mode=mode, **overrides).setup(
        scene_box=SceneBox(torch.tensor([[-1.0] * 3, [1.0] * 3])), num_train_data=1, metadata=meta)


def _camera() -> Cameras:
    c2w = look_at_c2w_gl(np.array([0.0, 0.3, 3.0]))[:3]
    return Cameras(camera_to_worlds=torch.tensor(c2w[None], dtype=torch.float32), fx=20.0, fy=20.0, cx=W / 2,
                   cy=H / 2, width=W, height=H, camera_type=CameraType.PERSPECTIVE)


def test_random_background_in_stage2(tmp_path):
    model = _model(tmp_path, "random")
    model.train()
    image = torch.full((H, W, 3), 200, dtype=torch.uint8)
    mask = torch.zeros(H, W, 1, dtype=torch.bool)
    mask[:, : W // 2] = True
    outs = []
    for step in (3, 4):
        model.step = step
        out = model.get_outputs(_camera())
        target = model._gt({"image": image, "mask": mask}, out)
        assert torch.allclose(target[~mask[..., 0]], out["background"].expand(int((~mask).sum()), 3))
        assert torch.allclose(target[mask[..., 0]], torch.full((int(mask.sum()), 3), 200 / 255))
        outs.append(out)
    (a, b), alpha = outs, outs[0]["accumulation"].detach()
    assert not torch.equal(a["background"], b["background"]) and float((1 - alpha).max()) > 0.1
    assert torch.allclose(a["rgb"] - b["rgb"], (1 - alpha) * (a["background"] - b["background"]), atol=1e-5)
    model.eval()
    assert "background" not in model.get_outputs_for_camera(_camera())


def test_auto_background_follows_the_masks(tmp_path):
    assert _model(tmp_path, "auto").random_background is False  # metadata without has_masks
    model = _model(tmp_path, "fixed")
    model.train()
    out = model.get_outputs(_camera())
    assert torch.equal(out["background"], model.background)


def test_antialiased_reaches_the_renderer(tmp_path):
    # the bound Gaussians are thin and sub-pixel here: the compensated opacity covers less
    alpha = {}
    for on in (False, True):
        model = _model(tmp_path, "fixed", antialiased=on)
        model.eval()
        alpha[on] = float(model.get_outputs_for_camera(_camera())["accumulation"].sum())
    assert 0 < alpha[True] < 0.9 * alpha[False]


def test_normal_vertex_motion_keeps_vertices_on_their_normals(tmp_path):
    free, normal = _model(tmp_path, "fixed"), _model(tmp_path, "fixed", vertex_motion="normal")
    assert normal.gauss_params["vertex_offsets"].shape == (len(normal.base_vertices), 1)
    for model in (free, normal):
        model.train()
        out = model.get_outputs(_camera())
        loss = sum(model.get_loss_dict(out, {"image": torch.full((H, W, 3), 90, dtype=torch.uint8)}).values())
        loss.backward()
        with torch.no_grad():
            model.gauss_params["vertex_offsets"].sub_(model.gauss_params["vertex_offsets"].grad.sign())
    moved = normal.vertices.detach() - normal.base_vertices
    assert float(moved.norm(dim=-1).max()) > 0
    torch.testing.assert_close(moved[:, :2], torch.zeros_like(moved[:, :2]))  # the grid lies in z = 0
    assert float((free.vertices.detach() - free.base_vertices)[:, :2].abs().max()) > 0


def test_layer_tolerance_reaches_the_renderer(tmp_path):
    # one flat mesh: its overlapping Gaussians form one layer, averaged instead of blended in order
    rgb = {}
    for tol in (0.0, 0.01):  # relative depth: layer_tolerance_px = tol * fx
        model = _model(tmp_path, "fixed", layer_tolerance_px=tol * float(_camera().fx.reshape(-1)[0]))
        model.gauss_params["features_dc"].data[::2] += 1.0  # alternate the face colours
        model.gauss_params["opacities"].data.fill_(2.0)  # opaque enough that the blending order shows
        model.eval()
        rgb[tol] = model.get_outputs_for_camera(_camera())["rgb"]
    assert float((rgb[0.0] - rgb[0.01]).abs().max()) > 0.01
