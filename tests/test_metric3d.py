"""Metric3D priors through the real onnxruntime path, with small ONNX models of every export signature."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from sugar2d_method.priors.generate import generate_priors
from sugar2d_method.priors.metric3d import (
    CANONICAL_FOCAL,
    DYNAMIC_INPUT_SIZE,
    Metric3D,
    Prediction,
    file_sha256,
    fit_and_pad,
    unpad_and_resize,
)
from sugar2d_method.synth.scene import SynthConfig, write_scene
from tests import onnx_fixtures as fx

INNER = (slice(4, -4), slice(4, -4))  # bilinear resampling is exact on a linear ramp away from the border


def ramp(h: int, w: int) -> np.ndarray:
    x, y = np.meshgrid(np.linspace(40, 220, w), np.linspace(30, 200, h))
    return np.stack([x, y, (x + y) / 2], axis=-1).astype(np.float32)


def grey_seen(model: Metric3D, pred: Prediction, image: np.ndarray, K: np.ndarray) -> np.ndarray:
    """The mean colour the model saw, from its depth (undoing the canonical-focal rescaling)."""
    s = min(model.input_size[0] / image.shape[0], model.input_size[1] / image.shape[1])
    return pred.depth / (K[0, 0] * s / CANONICAL_FOCAL) / model.depth_factor


SIGNATURES = {
    "official fixed": (lambda p: fx.official(p), None),
    "onnx-community dynamic, rank-3 depth, confidence": (lambda p: fx.build(p), (56, 84)),
    "dynamic, output smaller than its input (H' != H)": (lambda p: fx.build(p, out_formula=(2, 1, 1, 1)), (56, 84)),
    "fp16": (lambda p: fx.build(p, fp16=True), (56, 84)),
    "fp16 with external data": (lambda p: fx.build(p, fp16=True, external_data=p.name + "_data"), (56, 84)),
    "metadata normalisation and PredictionFactor": (
        lambda p: fx.build(p, input_name="image", dynamic=False, out_formula=(1, 1, 1, 1),
                           normalization={"mean": [0.485, 0.456, 0.406], "std": [0.229, 0.224, 0.225]},
                           metadata={"PredictionFactor": "2.5"}), None),
    "4-channel normal (confidence in channel 4)": (
        lambda p: fx.build(p, depth_name="pred_depth", depth_rank=4, normal_name="pred_normal", normal_channels=4,
                           confidence_name=None), (56, 84)),
}


@pytest.mark.parametrize("signature", list(SIGNATURES))
def test_every_export_signature_predicts_what_it_saw(tmp_path, signature):
    make, size = SIGNATURES[signature]
    model = Metric3D(make(tmp_path / "model.onnx"), size)
    image = ramp(60, 90)
    K = np.array([[80.0, 0, 45], [0, 80.0, 30], [0, 0, 1]])
    pred = model.predict("view", image, K)
    grey, normal, kappa = fx.expected(image)
    atol = 0.2 if "fp16" in signature else 0.01  # fp16 carries ~3 significant digits
    np.testing.assert_allclose(grey_seen(model, pred, image, K)[INNER], grey[INNER], atol=atol)
    if signature == "official fixed":
        assert pred.normal is None and pred.confidence is None and not model.has_normals
        return
    assert model.has_normals and model.has_confidence
    unit = pred.normal / np.linalg.norm(pred.normal, axis=-1, keepdims=True)
    np.testing.assert_allclose(unit[INNER], normal[INNER], atol=2e-3 if "fp16" in signature else 1e-5)
    np.testing.assert_allclose(pred.confidence[INNER], kappa[INNER], atol=2e-3 if "fp16" in signature else 1e-5)
    if signature == "metadata normalisation and PredictionFactor":
        assert model.depth_factor == 2.5
    if "external" in signature:
        assert [p.name for p in model.files] == ["model.onnx", "model.onnx_data"]
        assert set(model.identity()["model_files"]) == {"model.onnx", "model.onnx_data"}


def test_resize_pad_round_trip_and_canonical_focal(tmp_path):
    model = Metric3D(fx.official(tmp_path / "d.onnx"))
    assert model.input_size == (32, 48) and not model.dynamic
    image = ramp(60, 60)  # square into a 32x48 input: resized to 32x32, padded 8 px left and right
    K = np.array([[500.0, 0, 30], [0, 500.0, 30], [0, 0, 1]])
    padded, s, pad = fit_and_pad(image, (32, 48))
    assert s == pytest.approx(32 / 60) and pad == (0, 0, 8, 8)
    assert padded[0, 0, 0] == pytest.approx(123.675)
    pred = model.predict("view", image, K)
    gray = pred.depth / (500.0 * s / CANONICAL_FOCAL)
    np.testing.assert_allclose(gray[:, 3:-3], image[:, 3:-3].mean(-1), atol=1.0)


def test_an_output_of_another_size_is_resized_to_the_input_before_unpadding():
    image = ramp(40, 60)
    padded, s, pad = fit_and_pad(image, (518, 518))  # 518 -> the ViT decoder's 516
    import cv2

    out = cv2.resize(padded, (516, 516), interpolation=cv2.INTER_LINEAR)
    back = unpad_and_resize(out, pad, (40, 60), fed=(518, 518))
    np.testing.assert_allclose(back[INNER], image[INNER], atol=1.5)


def test_input_size_of_dynamic_and_fixed_exports(tmp_path):
    dynamic = fx.build(tmp_path / "dyn.onnx")
    assert Metric3D(dynamic).input_size == DYNAMIC_INPUT_SIZE
    assert Metric3D(dynamic, (308, 532)).input_size == (308, 532)
    with pytest.raises(ValueError, match=r"must be two positive multiples of 28"):
        Metric3D(dynamic, (300, 532))
    fixed = fx.official(tmp_path / "fixed.onnx")
    with pytest.raises(ValueError, match=r"input is fixed at \(32, 48\)"):
        Metric3D(fixed, (56, 84))


def test_the_metric3d_formula_keeps_multiples_of_28(tmp_path):
    model = Metric3D(fx.build(tmp_path / "m.onnx"), (56, 84))  # H' = 4·⌊3.5·⌊H/14⌋⌋ = H for multiples of 28
    out = model.session.run(None, {"pixel_values": np.zeros((1, 3, 56, 84), np.float32)})
    assert out[0].shape == (1, 56, 84) and out[1].shape == (1, 3, 56, 84)
    odd = model.session.run(None, {"pixel_values": np.zeros((1, 3, 518, 518), np.float32)})
    assert odd[0].shape == (1, 516, 516)  # as the onnx-community files do


def test_unusable_files_are_refused_with_their_signature(tmp_path):
    with pytest.raises(ValueError, match=r"unsupported ONNX signature: inputs \[\('x'.*supported: one input 'image' or 'pixel_values'"):
        Metric3D(fx.build(tmp_path / "x.onnx", input_name="x"))
    with pytest.raises(ValueError, match=r"unsupported ONNX signature: .*'disparity'"):
        Metric3D(fx.build(tmp_path / "o.onnx", depth_name="disparity", normal_name=None, confidence_name=None))
    with pytest.raises(ValueError, match=r"unknown model metadata PredictionFactor 'log'"):
        Metric3D(fx.build(tmp_path / "p.onnx", metadata={"PredictionFactor": "log"}))
    with pytest.raises(ValueError, match=r"metadata Normalization .* is not a mean and std"):
        Metric3D(fx.build(tmp_path / "n.onnx", metadata={"Normalization": "imagenet"}))
    ext = fx.build(tmp_path / "e.onnx", external_data="e.onnx_data")
    (tmp_path / "e.onnx_data").unlink()
    with pytest.raises(ValueError, match=r"external-data file\(s\) e.onnx_data, not found beside it"):
        Metric3D(ext)
    (tmp_path / "bad.onnx").write_bytes(b"\x00garbage")
    with pytest.raises(ValueError, match="not a loadable ONNX model"):
        Metric3D(tmp_path / "bad.onnx")
    with pytest.raises(ValueError, match="Metric3D ONNX file not found"):
        Metric3D(tmp_path / "none.onnx")


def _scene(tmp_path: Path, **kw) -> Path:
    scene = tmp_path / "scene"
    write_scene(scene, SynthConfig(views=5, width=64, height=48, **kw))
    return scene


def test_sugar2d_priors_with_an_onnx_community_file_writes_what_the_network_saw(tmp_path):
    from tests.helpers import run_ok

    scene = tmp_path / "scene"  # images of the size fed (56x84): no resampling, the maps match pixel for pixel
    write_scene(scene, SynthConfig(views=4, width=84, height=56))
    model = fx.build(tmp_path / "model_fp16.onnx", fp16=True, external_data="model_fp16.onnx_data")
    run_ok(["sugar2d-priors", "--data", str(scene), "--model", str(model), "--input-size", "56", "84",
            "--far-factor", "0"], tmp_path)  # grey as depth has no geometry a far limit could judge
    manifest = json.loads((scene / "priors" / "manifest.json").read_text())
    assert manifest["normals"] == "predicted" and manifest["confidence"] == "predicted"
    assert manifest["model_files"] == {"model_fp16.onnx": file_sha256(model),
                                       "model_fp16.onnx_data": file_sha256(tmp_path / "model_fp16.onnx_data")}
    assert manifest["input_size"] == [56, 84]
    for stem, entry in manifest["images"].items():
        rgb = np.asarray(Image.open(scene / "images" / f"{stem}.png").convert("RGB"), dtype=np.float32)
        grey, normal, kappa = fx.expected(rgb)
        depth = np.load(scene / "priors" / "depth" / f"{stem}.npy")
        seen = grey > 10  # the object (the background is black: grey 0, no depth)
        assert ((depth > 0) == (grey > 0)).all() and seen.sum() > 500
        ratio = depth[seen] / grey[seen]  # one factor (focal rescaling × SfM scale) per image
        assert ratio.std() / ratio.mean() < 2e-3
        written = np.load(scene / "priors" / "normal" / f"{stem}.npy")
        np.testing.assert_allclose(written, normal, atol=3e-3)  # the predicted normals, not derived ones
        np.testing.assert_allclose(np.load(scene / "priors" / "confidence" / f"{stem}.npy"), kappa, atol=3e-3)


class GTPriorModel:
    """A prior source returning a view's exact GT depth times a known per-image factor."""

    depth_kind = "metric"

    def __init__(self, scene: Path, factors: dict, blind: str) -> None:
        self.scene, self.factors, self.blind, self.calls = scene, factors, blind, 0

    def identity(self) -> dict:
        return {"source": "test"}

    def describe(self) -> dict:
        return {"normals": "predicted", "confidence": "none"}

    def predict(self, stem, rgb, K):
        self.calls += 1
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
    model = GTPriorModel(scene, factors, blind=stems[-1])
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
        assert not entry["fallback"] and entry["far"] > 0
        assert entry["scale"] * factors[stem] == pytest.approx(2.0, rel=0.01)  # 2 = nerfstudio scale
        gt = np.load(scene / "gt" / "depth" / f"{stem}.npy")
        prior = np.load(scene / "priors" / "depth" / f"{stem}.npy")
        np.testing.assert_allclose(prior[gt > 0], gt[gt > 0], rtol=0.01)
    last = manifest["images"][stems[-1]]
    assert last["fallback"] and last["scale"] == pytest.approx(manifest["scene_scale"])
    assert model.calls == len(stems)
    generate_priors(scene / "priors", model, paths, np.repeat(K[None], len(paths), 0), c2ws_ns, points * 2.0, 2.0)
    assert model.calls == len(stems)  # nothing redone
    generate_priors(scene / "priors", model, paths, np.repeat(K[None], len(paths), 0), c2ws_ns, points * 2.0, 2.0,
                    far_factor=5.0)
    assert model.calls == 2 * len(stems)  # other settings: everything redone


def test_depth_beyond_the_far_limit_is_no_prior(tmp_path):
    scene = tmp_path / "scene"
    write_scene(scene, SynthConfig(views=3, width=64, height=48, sparse_outlier_fraction=0.0))
    meta = json.loads((scene / "transforms.json").read_text())
    stems = [Path(f["file_path"]).stem for f in meta["frames"]]
    model = GTPriorModel(scene, {s: 1.0 for s in stems}, blind="none")
    real_predict = model.predict

    def with_sky(stem, rgb, K):
        pred = real_predict(stem, rgb, K)
        pred.depth[pred.depth == 0] = 1e4  # "sky": a confident, meaningless depth where there is no object
        return pred

    model.predict = with_sky
    K = np.array([[meta["fl_x"], 0, meta["cx"]], [0, meta["fl_y"], meta["cy"]], [0, 0, 1]])
    import open3d as o3d

    points = np.asarray(o3d.io.read_point_cloud(str(scene / "sparse_pc.ply")).points)
    paths = [scene / f["file_path"] for f in meta["frames"]]
    generate_priors(scene / "priors", model, paths, np.repeat(K[None], 3, 0),
                    np.array([f["transform_matrix"] for f in meta["frames"]]), points, 1.0)
    for stem in stems:
        gt = np.load(scene / "gt" / "depth" / f"{stem}.npy")
        prior = np.load(scene / "priors" / "depth" / f"{stem}.npy")
        assert (prior[gt == 0] == 0).all() and (prior[gt > 0] > 0).mean() > 0.99


def test_datamanager_predicts_missing_priors_and_stops_offline_before_training(tmp_path, monkeypatch):
    from nerfstudio.data.dataparsers.nerfstudio_dataparser import NerfstudioDataParserConfig

    from sugar2d_method.data.datamanager import Sugar2DDataManagerConfig

    scene = _scene(tmp_path)
    parser = NerfstudioDataParserConfig(data=scene, load_3D_points=True)
    with pytest.raises(ValueError, match=r"prior folder not found.*predicting them failed: model metric3d-vit-small: "
                                         r"not in the cache .*curl -L -o model_fp16.onnx .*sugar2d-2dgs"):
        Sugar2DDataManagerConfig(dataparser=parser).setup(device="cpu")
    assert not (scene / "priors" / "manifest.json").exists()
    monkeypatch.setenv("SUGAR2D_METRIC3D_ONNX", str(fx.official(tmp_path / "m.onnx")))
    dm = Sugar2DDataManagerConfig(dataparser=parser).setup(device="cpu")
    manifest = json.loads((scene / "priors" / "manifest.json").read_text())
    assert len(manifest["images"]) == 5 and manifest["normals"] == "from depth" and manifest["confidence"] == "none"
    assert dm.cached_train[0]["prior_depth"].shape == (48, 64, 1) and "prior_confidence" not in dm.cached_train[0]
    assert not dm.train_dataset.metadata["has_prior_confidence"]


def test_confidence_reaches_the_batch_and_weights_the_normal_prior(tmp_path):
    import torch
    from nerfstudio.data.dataparsers.nerfstudio_dataparser import NerfstudioDataParserConfig

    from sugar2d_method.data.datamanager import Sugar2DDataManagerConfig
    from sugar2d_method.stage1.losses import normal_prior_loss

    scene = _scene(tmp_path)
    parser = NerfstudioDataParserConfig(data=scene, load_3D_points=True)
    dm = Sugar2DDataManagerConfig(dataparser=parser, prior_model=str(fx.build(tmp_path / "m.onnx"))).setup(device="cpu")
    assert dm.train_dataset.metadata["has_prior_confidence"]
    data = dm.cached_train[0]
    rgb = data["image"].numpy()[..., :3].astype(np.float32)
    rgb = rgb * 255 if rgb.max() <= 1 else rgb
    kappa = data["prior_confidence"][..., 0].numpy()
    diff = np.abs(kappa - fx.expected(rgb)[2])[INNER]  # resampled up to 616x1064 and back: edges blur a little
    assert diff.mean() < 3e-3 and diff.max() < 0.05
    # Ln weighted by κ is the κ-weighted mean of 1 - N·Ñ
    n = torch.nn.functional.normalize(torch.randn(48, 64, 3), dim=-1)
    prior = data["prior_normal"]
    w = torch.from_numpy(kappa)
    want = ((1 - (n * prior).sum(-1)) * w).sum() / w.sum()
    assert float(normal_prior_loss(n, prior, w)) == pytest.approx(float(want), rel=1e-5)


class PatternModel:
    """A prior source whose depth/normal are per-pixel functions of the colour it is given:
    the stored prior then tells which image the network saw, pixel by pixel."""

    depth_kind = "metric"

    def __init__(self) -> None:
        self.sizes = []

    def identity(self) -> dict:
        return {"source": "pattern"}

    def describe(self) -> dict:
        return {"normals": "predicted", "confidence": "none"}

    def predict(self, stem, rgb, K):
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
    model = PatternModel()
    manifest = generate_priors(tmp_path / "priors", model, outputs.image_filenames, cams.get_intrinsics_matrices().numpy(),
                               cams.camera_to_worlds.numpy(), outputs.metadata["points3D_xyz"].numpy(),
                               float(outputs.dataparser_scale), far_factor=0,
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


def test_a_graph_that_fails_optimised_loads_without_optimisations(tmp_path, monkeypatch):
    import onnxruntime as ort

    real = ort.InferenceSession
    levels = []

    def picky(path, sess_options=None, providers=None):  # like fp16 graphs some onnxruntime builds reject
        levels.append(sess_options.graph_optimization_level)
        if sess_options.graph_optimization_level != ort.GraphOptimizationLevel.ORT_DISABLE_ALL:
            raise RuntimeError("Type Error: Type (tensor(float16)) of output arg is invalid")
        return real(path, sess_options=sess_options, providers=providers)

    monkeypatch.setattr(ort, "InferenceSession", picky)
    model = Metric3D(fx.build(tmp_path / "m.onnx", fp16=True), (56, 84))
    assert levels == [ort.GraphOptimizationLevel.ORT_ENABLE_ALL, ort.GraphOptimizationLevel.ORT_DISABLE_ALL]
    assert model.predict("v", ramp(30, 40), np.array([[40.0, 0, 20], [0, 40.0, 15], [0, 0, 1]])).depth.max() > 0
