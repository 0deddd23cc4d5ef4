"""Small meshes, cameras and scenes with known content shared by the tests."""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import numpy as np
from PIL import Image


def grid_plane(n: int, z: float, lo: float, hi: float) -> tuple[np.ndarray, np.ndarray]:
    """A flat square [lo,hi]^2 at height z as an n x n grid of quads (2 triangles each)."""
    xs = np.linspace(lo, hi, n + 1)
    v = np.array([[x, y, z] for y in xs for x in xs])
    f = []
    for i in range(n):
        for j in range(n):
            a = i * (n + 1) + j
            f += [[a, a + 1, a + n + 2], [a, a + n + 2, a + n + 1]]
    return v, np.array(f)


def look_at_c2w_gl(center: np.ndarray, target: np.ndarray = np.zeros(3)) -> np.ndarray:
    """OpenGL camera-to-world (x right, y up, z back) at `center` looking at `target`, z up."""
    back = center - target
    back = back / np.linalg.norm(back)
    right = np.cross([0.0, 0.0, 1.0], back)
    right = right / np.linalg.norm(right)
    up = np.cross(back, right)
    c2w = np.eye(4)
    c2w[:3, :3] = np.stack([right, up, back], axis=1)
    c2w[:3, 3] = center
    return c2w


def pattern_image(w: int, h: int) -> np.ndarray:
    """A uint8 RGB pattern of sinusoids (10 px period in x, 8 px in y): a pixel shift changes it a lot."""
    x, y = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    rgb = np.stack([0.5 + 0.3 * np.sin(2 * np.pi * x / 10), 0.5 + 0.3 * np.sin(2 * np.pi * y / 8), np.full_like(x, 0.5)], axis=-1)
    return (rgb * 255).round().astype(np.uint8)


def pattern_priors(image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Prior depth and normal that are smooth functions of the pattern image's colours."""
    rgb = image.astype(np.float32) / 255.0
    depth = 1.0 + rgb[..., 0]
    n = np.stack([rgb[..., 0] - 0.5, rgb[..., 1] - 0.5, -np.ones_like(depth)], axis=-1)
    return depth.astype(np.float32), (n / np.linalg.norm(n, axis=-1, keepdims=True)).astype(np.float32)


def write_pattern_scene(root, n: int = 4, w: int = 40, h: int = 30, k1: float = 0.0, priors: bool = True) -> list:
    """A nerfstudio-data scene of `n` pattern images (OPENCV camera with radial k1) plus matching
    priors in <root>/priors; returns the image stems."""
    root = Path(root)
    (root / "images").mkdir(parents=True)
    image = pattern_image(w, h)
    depth, normal = pattern_priors(image)
    frames, stems = [], []
    for i in range(n):
        stem = f"img_{i:03d}"
        Image.fromarray(image).save(root / "images" / f"{stem}.png")
        angle = 2 * np.pi * i / n
        c2w = look_at_c2w_gl(np.array([3 * np.cos(angle), 3 * np.sin(angle), 1.0]))
        frames.append({"file_path": f"images/{stem}.png", "transform_matrix": c2w.tolist()})
        stems.append(stem)
        if priors:
            for kind, arr in (("depth", depth), ("normal", normal)):
                (root / "priors" / kind).mkdir(parents=True, exist_ok=True)
                np.save(root / "priors" / kind / f"{stem}.npy", arr)
    meta = {"camera_model": "OPENCV", "fl_x": 30.0, "fl_y": 30.0, "cx": w / 2, "cy": h / 2, "w": w, "h": h,
            "k1": k1, "k2": 0.0, "p1": 0.0, "p2": 0.0, "frames": frames}
    (root / "transforms.json").write_text(json.dumps(meta))
    return stems


def run_ok(cmd: list, cwd: Path) -> subprocess.CompletedProcess:
    """Run a console command on the CPU (no CUDA devices); fail the test with its output otherwise."""
    env = {**os.environ, "CUDA_VISIBLE_DEVICES": ""}
    out = subprocess.run([str(c) for c in cmd], capture_output=True, text=True, timeout=900, env=env, cwd=cwd)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    return out
