"""Small meshes, cameras and scenes with known content shared by the tests."""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path
from types import ModuleType

import numpy as np
from PIL import Image

from sugar2d_method.data.datamanager import PriorView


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


def sphere_view(centre: np.ndarray, w=64, h=48, f=60.0, radius=0.5) -> PriorView:
    """A camera at `centre` looking at a textured sphere at the origin, with the exact depth and normals
    as its prior (a dark background without prior)."""
    K = np.array([[f, 0, w / 2], [0, f, h / 2], [0, 0, 1]])
    c2w = look_at_c2w_gl(centre) @ np.diag([1.0, -1.0, -1.0, 1.0])
    x, y = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    d = np.stack([x, y, np.ones_like(x)], -1) @ np.linalg.inv(K).T @ c2w[:3, :3].T  # world directions, z-depth 1
    o = c2w[:3, 3]
    b, a = d @ o, (d * d).sum(-1)
    disc = b * b - a * (o @ o - radius**2)
    hit_sphere = disc > 0
    depth = np.where(hit_sphere, (-b - np.sqrt(np.maximum(disc, 0))) / a, 0.0)
    hit = o + d * depth[..., None]
    freq = np.random.default_rng(99).normal(size=(16, 3)) * 12.0  # the same texture in every view
    phase = np.random.default_rng(98).uniform(0, 2 * np.pi, 16)
    grey = np.where(hit_sphere, 0.5 + 0.4 * np.sin(hit @ freq.T + phase).mean(-1), 0.1)
    normal = np.where(hit_sphere[..., None], (hit / radius) @ c2w[:3, :3], 0.0)
    return PriorView(K=K, c2w=c2w, image=np.repeat(grey[..., None], 3, -1).astype(np.float32),
                     depth=depth.astype(np.float32), normal=normal.astype(np.float32), mask=None)


def sphere_on_a_wall(noise: float, seed: int = 0) -> tuple[PriorView, np.ndarray]:
    """A sphere in front of a flat wall (prior normals with per-pixel noise); the sphere's pixels."""
    view = sphere_view(np.array([0.0, -2.0, 0.0]), w=96, h=72, f=80.0)
    sphere = view.depth > 0
    rng = np.random.default_rng(seed)
    wall = np.array([0.0, 0.0, -1.0]) + rng.normal(scale=noise, size=view.normal.shape)
    wall /= np.linalg.norm(wall, axis=-1, keepdims=True)
    view.normal[~sphere] = wall[~sphere]
    view.depth[~sphere] = 3.0
    return view, sphere


def benchmark_script(name: str) -> ModuleType:
    """benchmarks/<name>.py loaded as a module (benchmarks/ on sys.path, for the siblings it imports)."""
    folder = Path(__file__).resolve().parents[1] / "benchmarks"
    if str(folder) not in sys.path:
        sys.path.insert(0, str(folder))
    spec = importlib.util.spec_from_file_location(name, folder / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module
