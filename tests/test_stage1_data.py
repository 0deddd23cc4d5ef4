"""The datamanager serves priors aligned with the (undistorted) images, and rejects bad prior folders."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from nerfstudio.data.dataparsers.colmap_dataparser import ColmapDataParserConfig
from nerfstudio.data.dataparsers.nerfstudio_dataparser import NerfstudioDataParserConfig

from sugar2d_method.data.datamanager import Sugar2DDataManagerConfig
from sugar2d_method.data.priors import find_prior_files
from tests.helpers import pattern_priors, write_pattern_scene


def _datamanager(root: Path, **kw):
    cfg = Sugar2DDataManagerConfig(dataparser=NerfstudioDataParserConfig(data=root, load_3D_points=False, eval_mode="all"),
                                   cache_images_type="uint8", **kw)
    return cfg.setup(device="cpu")


def _expected_from_image(image: torch.Tensor) -> tuple[np.ndarray, np.ndarray]:
    return pattern_priors(image.numpy()[..., :3])


def test_priors_served_and_scaled_like_the_poses(tmp_path):
    write_pattern_scene(tmp_path, n=3)
    dm = _datamanager(tmp_path)
    scale = float(dm.train_dataparser_outputs.dataparser_scale)
    data = dm.cached_train[0]
    depth, normal = _expected_from_image(data["image"])
    assert data["prior_depth"].shape == (30, 40, 1) and data["prior_normal"].shape == (30, 40, 3)
    np.testing.assert_allclose(data["prior_depth"][..., 0].numpy(), depth * scale, rtol=1e-6)
    np.testing.assert_allclose(data["prior_normal"].numpy(), normal, atol=1e-6)
    assert scale != pytest.approx(1.0)  # the check above would not see a missing scale otherwise


def test_priors_follow_nerfstudio_undistortion(tmp_path):
    write_pattern_scene(tmp_path, n=3, k1=-0.25)
    dm = _datamanager(tmp_path)
    scale = float(dm.train_dataparser_outputs.dataparser_scale)
    data = dm.cached_train[1]
    h, w = data["image"].shape[:2]
    assert (h, w) != (30, 40)  # undistortion cropped the image and rewrote the intrinsics
    assert data["prior_depth"].shape[:2] == (h, w) and data["prior_normal"].shape[:2] == (h, w)
    depth, normal = _expected_from_image(data["image"])
    served = data["prior_depth"][..., 0].numpy() / scale
    valid = served > 0
    assert valid.mean() > 0.9
    # the prior was warped exactly like the image: the colour->prior relation still holds per pixel
    assert np.abs(served[valid] - depth[valid]).max() < 3 / 255
    cos = (data["prior_normal"].numpy()[valid] * normal[valid]).sum(-1)
    assert cos.min() > 0.999
    # without the warp the same comparison fails: the raw prior differs from the undistorted image
    raw = np.load(tmp_path / "priors" / "depth" / "img_001.npy")
    assert np.abs(raw[:h, :w] - depth).max() > 0.1


def test_colmap_dataparser_gets_priors(tmp_path):
    stems = write_pattern_scene(tmp_path, n=3)
    sparse = tmp_path / "colmap" / "sparse" / "0"
    sparse.mkdir(parents=True)
    (sparse / "cameras.txt").write_text("1 PINHOLE 40 30 30 30 20 15\n")
    lines = []
    for i, stem in enumerate(stems):
        angle = 2 * np.pi * i / 3
        lines += [f"{i + 1} 1 0 0 0 {np.cos(angle):.3f} 0 3 1 {stem}.png", ""]
    (sparse / "images.txt").write_text("\n".join(lines) + "\n")
    (sparse / "points3D.txt").write_text("1 0 0 0 128 128 128 0.1\n2 0.1 0 0 128 128 128 0.1\n")
    cfg = Sugar2DDataManagerConfig(dataparser=ColmapDataParserConfig(data=tmp_path, eval_mode="all", downscale_factor=1),
                                   cache_images_type="uint8")
    dm = cfg.setup(device="cpu")
    assert len(dm.cached_train) == 3
    assert dm.cached_train[2]["prior_normal"].shape == (30, 40, 3)
    assert len(dm.prior_views()) == 3


def test_missing_extra_and_missized_priors_are_named(tmp_path):
    stems = write_pattern_scene(tmp_path, n=3)
    (tmp_path / "priors" / "depth" / f"{stems[1]}.npy").unlink()
    np.save(tmp_path / "priors" / "depth" / "stray.npy", np.zeros((30, 40), np.float32))
    with pytest.raises(ValueError, match=r"missing for 1 image\(s\): img_001; 1 file\(s\) match no image: stray"):
        _datamanager(tmp_path)
    (tmp_path / "priors" / "depth" / "stray.npy").unlink()
    np.save(tmp_path / "priors" / "depth" / f"{stems[1]}.npy", np.zeros((15, 20), np.float32))
    with pytest.raises(ValueError, match=r"img_001\.npy \(shape \[15, 20\] float32, expected float \[30, 40\]\)"):
        _datamanager(tmp_path)


def test_missing_prior_folder_and_priors_off(tmp_path):
    write_pattern_scene(tmp_path, n=3, priors=False)
    with pytest.raises(ValueError, match=r"priors/depth: prior folder not found"):
        _datamanager(tmp_path)
    dm = _datamanager(tmp_path, load_priors=False)
    assert "prior_depth" not in dm.cached_train[0]
    assert "prior_views" not in dm.train_dataset.metadata


def test_find_prior_files_rejects_repeated_stems(tmp_path):
    with pytest.raises(ValueError, match="stems repeat: a"):
        find_prior_files(tmp_path, [Path("x/a.png"), Path("y/a.jpg")], [(4, 4), (4, 4)])


def test_metadata_says_whether_the_scene_has_masks(tmp_path):
    """`has_masks` drives the models' "auto" training background."""
    import json

    from PIL import Image

    plain, masked = tmp_path / "plain", tmp_path / "masked"
    write_pattern_scene(plain, n=3)
    assert _datamanager(plain).train_dataset.metadata["has_masks"] is False
    stems = write_pattern_scene(masked, n=3)
    meta = json.loads((masked / "transforms.json").read_text())
    (masked / "masks").mkdir()
    for frame, stem in zip(meta["frames"], stems):
        Image.fromarray(np.full((30, 40), 255, np.uint8)).save(masked / "masks" / f"{stem}.png")
        frame["mask_path"] = f"masks/{stem}.png"
    (masked / "transforms.json").write_text(json.dumps(meta))
    dm = _datamanager(masked)
    assert dm.train_dataset.metadata["has_masks"] is True and "mask" in dm.cached_train[0]
