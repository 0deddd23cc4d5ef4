"""Bring-your-own priors: relative depth, disparity and normals of a synthetic scene, imported and aligned."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from sugar2d_method.frames import FLIP_YZ
from sugar2d_method.priors.import_priors import fit_to_image, read_depth, read_normal
from sugar2d_method.synth.scene import SynthConfig, write_scene

NOISE = 0.01  # relative noise put on the imported maps


@pytest.fixture(scope="module")
def scene(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("import") / "scene"
    write_scene(root, SynthConfig(views=5, width=96, height=72))
    return root


def _frames(scene: Path):
    meta = json.loads((scene / "transforms.json").read_text())
    return [(Path(f["file_path"]).stem, np.array(f["transform_matrix"])) for f in meta["frames"]]


def _run(monkeypatch, *args: str) -> None:
    from sugar2d_method.cli import priors as priors_cli

    monkeypatch.setattr(sys, "argv", ["sugar2d-priors", *args])
    priors_cli.entrypoint()


def _gt(scene: Path, stem: str) -> np.ndarray:
    return np.load(scene / "gt" / "depth" / f"{stem}.npy")


def _relative_error(scene: Path, out: Path, stem: str) -> np.ndarray:
    gt = _gt(scene, stem)
    prior = np.load(out / "depth" / f"{stem}.npy")
    return np.abs(prior[gt > 0] / gt[gt > 0] - 1)


def test_relative_depth_is_scaled_per_image_and_the_sky_dropped(scene, tmp_path, monkeypatch):
    rng = np.random.default_rng(1)
    folder = tmp_path / "relative"
    folder.mkdir()
    factors = {}
    for stem, _ in _frames(scene):
        gt = _gt(scene, stem)
        factors[stem] = float(np.exp(rng.uniform(-2, 2)))  # an unknown scale per image
        rel = gt * factors[stem] * (1 + NOISE * rng.standard_normal(gt.shape))
        rel[gt == 0] = 100.0 * factors[stem] * gt.max()  # what a network says about the empty background
        np.save(folder / f"{stem}.npy", rel.astype(np.float32))
    out = tmp_path / "priors"
    _run(monkeypatch, "--data", str(scene), "--import-depth", str(folder), "--depth-kind", "relative", "--output", str(out))
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["source"] == "import" and manifest["depth_kind"] == "relative" and manifest["normals"] == "from depth"
    for stem, _ in _frames(scene):
        entry = manifest["images"][stem]
        assert not entry["fallback"] and entry["residual"] < 2 * NOISE and entry["inliers"] > 0.5 * entry["points"]
        err = _relative_error(scene, out, stem)
        assert np.median(err) < NOISE and np.percentile(err, 90) < 2.5 * NOISE
        prior = np.load(out / "depth" / f"{stem}.npy")
        assert (prior[_gt(scene, stem) == 0] == 0).all()  # beyond the far limit: no prior, never a surfel at infinity
        normal = np.load(out / "normal" / f"{stem}.npy")
        assert (np.linalg.norm(normal, axis=-1)[_gt(scene, stem) == 0] == 0).all()
    assert not (out / "confidence").exists() or not any((out / "confidence").iterdir())


def test_disparity_png_is_aligned_in_inverse_depth(scene, tmp_path, monkeypatch):
    rng = np.random.default_rng(2)
    folder = tmp_path / "disparity"
    folder.mkdir()
    for stem, _ in _frames(scene):
        gt = _gt(scene, stem)
        inv = np.where(gt > 0, 1 / np.maximum(gt, 1e-6), 0.0)
        a, b = rng.uniform(0.5, 2.0), rng.uniform(0.05, 0.3)  # disparity = (1/z - b') / a: affine-invariant
        disp = np.where(gt > 0, (inv * (1 + NOISE * rng.standard_normal(gt.shape)) - b * inv.max()) * a, 0.0)
        disp = np.clip(disp, 0, None)
        counts = np.round(disp / disp.max() * 65535).astype(np.uint16)  # a 16-bit PNG, as networks' tools save it
        cv2.imwrite(str(folder / f"{stem}.png"), counts)
    out = tmp_path / "priors"
    _run(monkeypatch, "--data", str(scene), "--import-depth", str(folder), "--depth-kind", "disparity", "--output", str(out))
    manifest = json.loads((out / "manifest.json").read_text())
    for stem, _ in _frames(scene):
        entry = manifest["images"][stem]
        assert not entry["fallback"] and entry["shift"] != 0.0
        err = _relative_error(scene, out, stem)
        valid = np.load(out / "depth" / f"{stem}.npy")[_gt(scene, stem) > 0] > 0
        assert valid.mean() > 0.95
        assert np.median(err[valid]) < NOISE and np.percentile(err[valid], 90) < 3 * NOISE


@pytest.mark.parametrize("frame", ["world", "camera-opengl"])
def test_imported_normals_end_up_in_the_opencv_camera_frame(scene, tmp_path, monkeypatch, frame):
    depth_dir, normal_dir = tmp_path / "d", tmp_path / "n"
    depth_dir.mkdir()
    normal_dir.mkdir()
    truth = {}
    for stem, c2w_gl in _frames(scene):
        np.save(depth_dir / f"{stem}.npy", _gt(scene, stem))
        world = np.load(scene / "gt" / "normal" / f"{stem}.npy")
        R = (c2w_gl @ FLIP_YZ)[:3, :3]  # OpenCV camera -> the data's world frame
        truth[stem] = world @ R  # = R^T n: the camera-frame normal
        n = world if frame == "world" else truth[stem] * np.array([1.0, -1.0, -1.0])
        rgb = np.round((n + 1) / 2 * 65535).astype(np.uint16)
        cv2.imwrite(str(normal_dir / f"{stem}.png"), rgb[..., ::-1])  # RGB stored as a 16-bit PNG
    out = tmp_path / "priors"
    flags = ["--normal-frame", "world"] if frame == "world" else ["--normal-axes", "opengl"]
    _run(monkeypatch, "--data", str(scene), "--import-depth", str(depth_dir), "--import-normal", str(normal_dir),
         "--depth-kind", "metric", *flags, "--output", str(out))
    assert json.loads((out / "manifest.json").read_text())["normals"] == "imported"
    for stem, _ in _frames(scene):
        gt = _gt(scene, stem) > 0
        written = np.load(out / "normal" / f"{stem}.npy")
        np.testing.assert_allclose(written[gt], truth[stem][gt], atol=1e-3)


def test_readers_and_bad_input(tmp_path, monkeypatch, scene):
    np.save(tmp_path / "a.npy", np.array([[1.0, np.nan], [-2.0, 3.0]], np.float32))
    np.testing.assert_array_equal(read_depth(tmp_path / "a.npy", 1.0), [[1, 0], [0, 3]])
    cv2.imwrite(str(tmp_path / "mm.png"), np.array([[1000, 2500]], np.uint16))
    np.testing.assert_allclose(read_depth(tmp_path / "mm.png", 0.001), [[1.0, 2.5]])
    monkeypatch.setenv("OPENCV_IO_ENABLE_OPENEXR", "1")
    cv2.imwrite(str(tmp_path / "d.exr"), np.array([[0.5, 2.0]], np.float32))
    np.testing.assert_allclose(read_depth(tmp_path / "d.exr", 1.0), [[0.5, 2.0]])
    cv2.imwrite(str(tmp_path / "colour.png"), np.zeros((4, 4, 3), np.uint8))
    with pytest.raises(ValueError, match=r"colour.png: depth must be one channel .*colour-mapped picture"):
        read_depth(tmp_path / "colour.png", 1.0)
    np.save(tmp_path / "chw.npy", np.stack([np.ones((2, 5)), np.zeros((2, 5)), np.zeros((2, 5))]))
    assert read_normal(tmp_path / "chw.npy").shape == (2, 5, 3)
    assert read_normal(tmp_path / "colour.png")[0, 0, 0] == -1.0
    with pytest.raises(ValueError, match=r"b.npy: 3x3, but its image is 4x8 \(the aspect ratios differ\)"):
        fit_to_image(np.ones((3, 3), np.float32), (4, 8), Path("b.npy"))
    half = fit_to_image(np.full((2, 4), 2.0, np.float32), (4, 8), Path("c.npy"))
    assert half.shape == (4, 8) and np.allclose(half, 2.0)
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(SystemExit):
        _run(monkeypatch, "--data", str(scene), "--import-depth", str(empty))
    with pytest.raises(SystemExit):
        _run(monkeypatch, "--data", str(scene), "--import-normal", str(empty))


def test_missing_files_are_named_in_one_line(tmp_path, scene, capsys, monkeypatch):
    folder = tmp_path / "some"
    folder.mkdir()
    stems = [s for s, _ in _frames(scene)]
    np.save(folder / f"{stems[0]}.npy", np.ones((72, 96), np.float32))
    with pytest.raises(SystemExit):
        _run(monkeypatch, "--data", str(scene), "--import-depth", str(folder))
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and f"no depth file for {len(stems) - 1} image(s): {stems[1]}" in err
