"""benchmarks/exact_prior_scene.py: a scene copy whose normal prior is the GT, exactly or with one realistic error."""

import json
from pathlib import Path

import numpy as np
import pytest

from tests.helpers import benchmark_script

exact = benchmark_script("exact_prior_scene")

H, W = 48, 64


def _angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.degrees(np.arccos(np.clip((a * b).sum(-1), -1.0, 1.0)))


@pytest.fixture()
def scene(tmp_path) -> Path:
    """Two views of a disc (a tilted plane) on sky, with random priors everywhere."""
    root = tmp_path / "scene"
    for d in ("gt/depth", "gt/normal", "priors/depth", "priors/normal", "images", "masks"):
        (root / d).mkdir(parents=True)
    yy, xx = np.mgrid[0:H, 0:W]
    disc = (yy - H / 2) ** 2 + (xx - W / 2) ** 2 < 15 ** 2
    rng = np.random.default_rng(3)
    frames = []
    for i in range(2):
        stem = f"frame_{i:05d}"
        np.save(root / "gt/depth" / f"{stem}.npy", np.where(disc, 2.0 + 0.01 * xx, 0.0).astype(np.float32))
        n = np.array([0.3, -0.2, 0.9]) / np.linalg.norm([0.3, -0.2, 0.9])
        np.save(root / "gt/normal" / f"{stem}.npy", np.where(disc[..., None], n, 0.0).astype(np.float32))
        np.save(root / "priors/depth" / f"{stem}.npy", rng.uniform(1, 3, (H, W)).astype(np.float32))
        prior_n = rng.standard_normal((H, W, 3))
        np.save(root / "priors/normal" / f"{stem}.npy", (prior_n / np.linalg.norm(prior_n, axis=-1, keepdims=True)).astype(np.float32))
        c2w = np.eye(4)
        c2w[:3, 3] = [0.1 * i, 0.0, 3.0]
        frames.append({"file_path": f"images/{stem}.png", "transform_matrix": c2w.tolist()})
    (root / "transforms.json").write_text(json.dumps({"frames": frames}))
    for name in ("gt_mesh.ply", "sparse_pc.ply"):
        (root / name).write_text("ply\n")
    return root


def _maps(root: Path, stem: str = "frame_00000") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    meta = json.loads((root / "transforms.json").read_text())
    gt = exact.camera_normals(np.load(root / "gt/normal" / f"{stem}.npy"), np.asarray(meta["frames"][0]["transform_matrix"]))
    return np.load(root / "priors/normal" / f"{stem}.npy"), gt, np.load(root / "gt/depth" / f"{stem}.npy") > 0


def test_exact_normals_replace_the_prior_on_the_surface_only(scene, tmp_path):
    exact.write(scene, tmp_path / "out", only="normal")
    prior, gt, surface = _maps(tmp_path / "out")
    scene_prior = np.load(scene / "priors/normal/frame_00000.npy")
    assert np.allclose(prior[surface], gt[surface], atol=1e-6)
    assert np.array_equal(prior[~surface], scene_prior[~surface])
    assert np.array_equal(np.load(tmp_path / "out/priors/depth/frame_00000.npy"), np.load(scene / "priors/depth/frame_00000.npy"))


def test_each_normal_error_is_the_one_asked_for(scene, tmp_path):
    angles = {}
    for error in exact.NORMAL_ERRORS:
        exact.write(scene, tmp_path / error, only="normal", normal_error=error)
        prior, gt, surface = _maps(tmp_path / error)
        assert np.allclose(np.linalg.norm(prior[surface], axis=-1), 1.0, atol=1e-5)
        angles[error] = np.where(surface, _angle_deg(prior, gt), np.nan)
    inner = np.zeros_like(surface)
    inner[H // 2 - 4:H // 2 + 5, W // 2 - 4:W // 2 + 5] = True  # > 8 px (the blur's 4 σ reach) inside the disc's edge
    edge = surface & ~np.pad(surface[1:-1, 1:-1] & surface[2:, 1:-1] & surface[:-2, 1:-1] & surface[1:-1, 2:] & surface[1:-1, :-2], 1)
    # blur: the constant normal field is kept inside, the sky's camera-facing normals bleed in at the edge
    assert np.nanmax(angles["blur"][inner]) < 0.1  # float32 round-off
    assert np.nanmedian(angles["blur"][edge]) > 5.0
    # noise: every pixel off by a few degrees, neighbours independent
    assert 1.0 < np.nanmedian(angles["noise"][inner]) < 8.0
    # distortion: a smooth field of a few degrees, nearly the same on neighbouring pixels (noise is not)
    assert 1.0 < np.nanmedian(angles["distortion"][inner]) < 15.0
    step = {}
    for error in ("distortion", "noise"):
        prior = np.load(tmp_path / error / "priors/normal/frame_00000.npy")
        step[error] = _angle_deg(prior[:, 1:], prior[:, :-1])[inner[:, 1:] & inner[:, :-1]]
    assert step["distortion"].max() < 1.0 < np.median(step["noise"])


def test_a_normal_error_needs_the_exact_normal_prior(scene, tmp_path):
    with pytest.raises(SystemExit, match="--normal-error blur: needs --only normal"):
        exact.write(scene, tmp_path / "out", only="depth", normal_error="blur")
    assert not (tmp_path / "out").exists()
