"""Metric3D priors through the real onnxruntime path, with tiny ONNX models built here."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image
from torch import nn

from sugar2d_method.priors.generate import generate_priors
from sugar2d_method.priors.metric3d import CANONICAL_FOCAL, Metric3D, fit_and_pad, unpad_and_resize
from sugar2d_method.synth.scene import SynthConfig, write_scene

IN_H, IN_W = 32, 48


class GrayDepth(nn.Module):
    """pred_depth = mean colour (0..255): the prediction shows where each input pixel went."""

    def forward(self, image):
        return image.mean(1, keepdim=True)


class GrayDepthAwayNormal(nn.Module):
    def forward(self, image):
        depth = image.mean(1, keepdim=True)
        normal = torch.cat([torch.zeros_like(depth), torch.zeros_like(depth), torch.ones_like(depth)], 1)
        return depth, normal


class WrongName(nn.Module):
    def forward(self, x):
        return x.mean(1, keepdim=True)


def export(module: nn.Module, path: Path, inputs=("image",), outputs=("pred_depth",)) -> Path:
    torch.onnx.export(module, (torch.zeros(1, 3, IN_H, IN_W),), str(path), input_names=list(inputs),
                      output_names=list(outputs), dynamo=False)
    return path


def ramp(h: int, w: int) -> np.ndarray:
    x = np.tile(np.linspace(40, 220, w, dtype=np.float32), (h, 1))
    return np.repeat(x[..., None], 3, axis=2)


def test_resize_pad_round_trip_and_canonical_focal(tmp_path):
    model = Metric3D(export(GrayDepth(), tmp_path / "d.onnx"))
    assert model.input_size == (IN_H, IN_W) and not model.has_normals
    image = ramp(60, 60)  # square into a 32x48 input: resized to 32x32, padded 8 px left and right
    K = np.array([[500.0, 0, 30], [0, 500.0, 30], [0, 0, 1]])
    padded, s, pad = fit_and_pad(image, (IN_H, IN_W))
    assert s == pytest.approx(32 / 60) and pad == (0, 0, 8, 8)
    assert padded[0, 0, 0] == pytest.approx(123.675)
    pred = model.predict(image, K)
    focal_factor = 500.0 * s / CANONICAL_FOCAL
    gray = pred.depth / focal_factor  # back to the mean colour the model saw
    inner = slice(3, -3)  # bilinear down/up-sampling is exact on a linear ramp away from the border
    np.testing.assert_allclose(gray[:, inner], image[:, inner, 0], atol=1.0)
    assert np.abs(pred.normal).sum() > 0 and np.allclose(np.linalg.norm(pred.normal[5:-5, 5:-5], axis=-1), 1, atol=1e-5)


def test_normal_output_is_used_and_faces_the_camera(tmp_path):
    model = Metric3D(export(GrayDepthAwayNormal(), tmp_path / "dn.onnx", outputs=("pred_depth", "pred_normal")))
    assert model.has_normals
    pred = model.predict(ramp(30, 45), np.array([[40.0, 0, 22.5], [0, 40.0, 15], [0, 0, 1]]))
    np.testing.assert_allclose(pred.normal[..., 2], -1.0, atol=1e-6)


def test_unpad_inverts_pad():
    img = np.random.default_rng(0).uniform(0, 255, (20, 50, 3)).astype(np.float32)
    padded, s, pad = fit_and_pad(img, (40, 40))
    assert pad[0] + pad[1] > 0
    back = unpad_and_resize(padded, pad, (20, 50))
    assert back.shape == img.shape


def test_wrong_signature_and_corrupt_files(tmp_path):
    with pytest.raises(ValueError, match=r"unsupported ONNX signature: inputs \[\('x'"):
        Metric3D(export(WrongName(), tmp_path / "w.onnx", inputs=("x",)))
    (tmp_path / "bad.onnx").write_bytes(b"\x00garbage")
    with pytest.raises(ValueError, match="not a loadable ONNX model"):
        Metric3D(tmp_path / "bad.onnx")
    with pytest.raises(ValueError, match="Metric3D ONNX file not found"):
        Metric3D(tmp_path / "none.onnx")


class GTPriorModel:
    """Duck-typed Metric3D: returns a view's exact GT depth times a known per-image factor."""

    def __init__(self, scene: Path, factors: dict, path: Path, blind: str) -> None:
        self.scene, self.factors, self.path, self.blind = scene, factors, path, blind
        self.input_size, self.provider, self.has_normals, self.calls = (8, 8), "test", True, 0
        self.by_bytes = {Image.open(p).tobytes(): p.stem for p in (scene / "images").glob("*.png")}

    def predict(self, rgb, K):
        from sugar2d_method.priors.metric3d import Prediction

        self.calls += 1
        stem = self.by_bytes[Image.fromarray(rgb).tobytes()]
        depth = np.load(self.scene / "gt" / "depth" / f"{stem}.npy") * self.factors[stem]
        if stem == self.blind:  # a view whose prior covers no SfM point
            depth[:] = 0.0
            depth[0, 0] = 1.0
        return Prediction(depth.astype(np.float32), np.zeros((*depth.shape, 3), np.float32))


def test_generate_recovers_per_image_scales_falls_back_and_skips(tmp_path):
    scene = tmp_path / "scene"
    write_scene(scene, SynthConfig(views=6, width=96, height=72, sparse_outlier_fraction=0.0))
    meta = json.loads((scene / "transforms.json").read_text())
    stems = [Path(f["file_path"]).stem for f in meta["frames"]]
    factors = {s: float(f) for s, f in zip(stems, np.exp(np.random.default_rng(0).uniform(-0.7, 0.7, len(stems))))}
    model = GTPriorModel(scene, factors, scene / "transforms.json", blind=stems[-1])
    K = np.array([[meta["fl_x"], 0, meta["cx"]], [0, meta["fl_y"], meta["cy"]], [0, 0, 1]])
    c2ws = np.array([f["transform_matrix"] for f in meta["frames"]])
    import open3d as o3d

    points = np.asarray(o3d.io.read_point_cloud(str(scene / "sparse_pc.ply")).points)
    # a "nerfstudio" frame scaled by 2 (depth must come back in the scene's units)
    c2ws_ns = c2ws.copy()
    c2ws_ns[:, :3, 3] *= 2.0
    paths = [scene / f["file_path"] for f in meta["frames"]]
    manifest = generate_priors(scene / "priors", model, paths, np.repeat(K[None], len(paths), 0), c2ws_ns,
                               points * 2.0, 2.0)
    for stem in stems[:-1]:
        entry = manifest["images"][stem]
        assert not entry["fallback"]
        assert entry["scale"] * factors[stem] == pytest.approx(2.0, rel=0.01)  # 2 = nerfstudio scale
        gt = np.load(scene / "gt" / "depth" / f"{stem}.npy")
        prior = np.load(scene / "priors" / "depth" / f"{stem}.npy")
        np.testing.assert_allclose(prior[gt > 0], gt[gt > 0], rtol=0.01)
    last = manifest["images"][stems[-1]]
    assert last["fallback"] and last["scale"] == pytest.approx(manifest["scene_scale"])
    assert model.calls == len(stems)
    generate_priors(scene / "priors", model, paths, np.repeat(K[None], len(paths), 0), c2ws_ns, points * 2.0, 2.0)
    assert model.calls == len(stems)  # nothing redone


def test_datamanager_writes_missing_priors_with_a_model_and_explains_without(tmp_path, monkeypatch):
    from nerfstudio.data.dataparsers.nerfstudio_dataparser import NerfstudioDataParserConfig

    from sugar2d_method.data.datamanager import Sugar2DDataManagerConfig

    monkeypatch.delenv("SUGAR2D_METRIC3D_ONNX", raising=False)
    scene = tmp_path / "scene"
    write_scene(scene, SynthConfig(views=5, width=64, height=48))
    parser = NerfstudioDataParserConfig(data=scene, load_3D_points=True)
    with pytest.raises(ValueError, match=r"prior folder not found.*sugar2d-priors --data SCENE.*--pipeline.datamanager.load-priors False"):
        Sugar2DDataManagerConfig(dataparser=parser).setup(device="cpu")
    onnx_path = export(GrayDepth(), tmp_path / "m.onnx")
    dm = Sugar2DDataManagerConfig(dataparser=parser, prior_model=onnx_path).setup(device="cpu")
    manifest = json.loads((scene / "priors" / "manifest.json").read_text())
    assert len(manifest["images"]) == 5 and manifest["normals"] == "from depth"
    assert dm.cached_train[0]["prior_depth"].shape == (48, 64, 1)


class PatternModel:
    """Duck-typed Metric3D whose depth/normal are per-pixel functions of the colour it is given:
    the stored prior then tells which image the network saw, pixel by pixel."""

    def __init__(self, path: Path) -> None:
        self.path, self.input_size, self.provider, self.has_normals, self.sizes = path, (8, 8), "test", True, []

    def predict(self, rgb, K):
        from sugar2d_method.priors.metric3d import Prediction
        from tests.helpers import pattern_priors

        self.sizes.append(rgb.shape[:2])
        depth, normal = pattern_priors(rgb)
        return Prediction(depth.astype(np.float32), normal.astype(np.float32))


def test_priors_are_predicted_on_the_undistorted_training_images(tmp_path):
    import open3d as o3d
    from nerfstudio.data.dataparsers.nerfstudio_dataparser import NerfstudioDataParserConfig

    from sugar2d_method.data.datamanager import Sugar2DDataManagerConfig, undistorted_loader
    from tests.helpers import pattern_priors, write_pattern_scene

    write_pattern_scene(tmp_path, n=3, k1=-0.25, priors=False)
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.random.default_rng(0).uniform(-0.4, 0.4, (300, 3))))
    o3d.io.write_point_cloud(str(tmp_path / "sparse_pc.ply"), pcd)
    meta = json.loads((tmp_path / "transforms.json").read_text())
    meta["ply_file_path"] = "sparse_pc.ply"
    (tmp_path / "transforms.json").write_text(json.dumps(meta))
    parser = NerfstudioDataParserConfig(data=tmp_path, load_3D_points=True, eval_mode="all")
    outputs = parser.setup().get_dataparser_outputs("train")
    cams = outputs.cameras
    model = PatternModel(tmp_path / "transforms.json")
    manifest = generate_priors(tmp_path / "priors", model, outputs.image_filenames, cams.get_intrinsics_matrices().numpy(),
                               cams.camera_to_worlds.numpy(), outputs.metadata["points3D_xyz"].numpy(),
                               float(outputs.dataparser_scale),
                               load=undistorted_loader(list(outputs.image_filenames), [cams[i : i + 1] for i in range(3)]))
    assert all(e["frame"] == "undistorted" and not e["fallback"] for e in manifest["images"].values())

    dm = Sugar2DDataManagerConfig(dataparser=parser, cache_images_type="uint8").setup(device="cpu")
    for data in dm.cached_train:
        h, w = data["image"].shape[:2]
        assert (h, w) != (30, 40) and model.sizes[0] == (h, w)  # the network saw the cropped, undistorted image
        assert data["prior_depth"].shape == (h, w, 1)
        depth, normal = pattern_priors(data["image"].numpy()[..., :3])
        ratio = data["prior_depth"][..., 0].numpy() / depth
        # one scale factor for the whole map, and the normals match pixel for pixel: no second warp
        assert ratio.std() / ratio.mean() < 1e-5
        np.testing.assert_allclose(data["prior_normal"].numpy(), normal, atol=1e-6)
