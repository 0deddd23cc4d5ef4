"""Monocular-network-like priors made from a synthetic scene's exact GT maps (`sugar2d-synth --priors`).

`degraded`: per image, the GT depth gets an unknown scale (log-uniform in [1/2, 2]), a Gaussian blur
(σ = `blur_px`, normalised inside the object so the background does not bleed in) and multiplicative
noise; the normals get the same blur and per-component noise, then unit length. The depth is then
scale-corrected against the scene's sparse points exactly as real priors are (`priors.scale_align`),
so what remains is the alignment error a real pipeline has. `gt`: the exact maps (for tests).
`realistic`: errors as monocular networks make them on photos (`Realism`): a per-image scale, a
smooth low-frequency distortion of the depth (a few %) and of the normals, edges blurred across depth
discontinuities (the foreground bleeds into the background, "flying pixels"), noise, and confident
garbage on the sky (a finite far depth and camera-facing normals, as networks give there). These
unaligned maps are kept in `priors_raw/` and aligned by the same import path a user's own maps take
(`priors.import_priors` + `priors.generate`: SfM scale fit, far limit), into `priors/`.
Written in the prior layout of `sugar2d_method/data/priors.py` (camera-frame normals).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import open3d as o3d
from scipy.ndimage import gaussian_filter

from sugar2d_method.frames import FLIP_YZ
from sugar2d_method.priors.scale_align import fit_depth_scale


@dataclass(frozen=True)
class Degradation:
    """How far the synthetic priors are from the truth."""

    scale_range: float = 2.0  # per-image scale drawn log-uniformly in [1/r, r] before alignment
    blur_px: float = 1.5  # Gaussian blur σ in pixels (monocular networks are smooth)
    depth_noise: float = 0.02  # multiplicative depth noise (std, relative)
    normal_noise: float = 0.1  # per-component normal noise before re-normalising (≈ 5-6°)


@dataclass(frozen=True)
class Realism:
    """Errors of `realistic` priors (see the module docstring)."""

    scale_range: float = 3.0  # per-image scale log-uniform in [1/r, r] (the network's unknown scale)
    distortion: float = 0.04  # std of the smooth multiplicative depth distortion (relative)
    normal_distortion: float = 0.08  # std of the smooth normal perturbation (per component, ≈ 5°)
    smooth_fraction: float = 0.2  # the distortions' length scale, × the image's smaller side
    edge_blur_px: float = 2.0  # blur across depth edges (σ, px)
    depth_noise: float = 0.01  # multiplicative pixel noise
    normal_noise: float = 0.05  # per-component pixel noise
    sky_depth: float = 8.0  # the sky's depth, × the view's median scene depth (finite and confident)


def _smooth_field(shape: tuple, sigma: float, rng: np.random.Generator) -> np.ndarray:
    """Zero-mean, unit-std Gaussian noise low-passed at `sigma` pixels."""
    f = gaussian_filter(rng.standard_normal(shape), sigma, mode="reflect")
    return (f - f.mean()) / max(f.std(), 1e-12)


def realistic_view(depth: np.ndarray, normal_cam: np.ndarray, rng: np.random.Generator,
                   cfg: Realism) -> tuple[np.ndarray, np.ndarray]:
    """One view's network-like, unaligned depth [H,W] and camera-frame normals [H,W,3] (sky filled)."""
    h, w = depth.shape
    valid = depth > 0
    sigma = cfg.smooth_fraction * min(h, w)
    d = np.where(valid, depth, cfg.sky_depth * np.median(depth[valid]) if valid.any() else 1.0).astype(np.float64)
    d *= np.exp(cfg.distortion * _smooth_field((h, w), sigma, rng))
    d = gaussian_filter(d, cfg.edge_blur_px) if cfg.edge_blur_px > 0 else d
    d *= (1 + cfg.depth_noise * rng.standard_normal(d.shape))
    d *= float(np.exp(rng.uniform(-np.log(cfg.scale_range), np.log(cfg.scale_range))))
    n = np.where(valid[..., None], normal_cam, np.array([0.0, 0.0, -1.0]))
    n = n + cfg.normal_distortion * np.stack([_smooth_field((h, w), sigma, rng) for _ in range(3)], -1)
    n = gaussian_filter(n, (cfg.edge_blur_px, cfg.edge_blur_px, 0)) if cfg.edge_blur_px > 0 else n
    n = n + cfg.normal_noise * rng.standard_normal(n.shape)
    n /= np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-12)
    return d.astype(np.float32), n.astype(np.float32)


def _masked_blur(x: np.ndarray, valid: np.ndarray, sigma: float) -> np.ndarray:
    if sigma <= 0:
        return x
    axes = (sigma, sigma) + (0,) * (x.ndim - 2)
    wv = valid.astype(np.float64) if x.ndim == 2 else valid[..., None].astype(np.float64)
    num = gaussian_filter(x * wv, axes)
    den = gaussian_filter(np.broadcast_to(wv, x.shape).astype(np.float64), axes)
    return np.where(den > 1e-6, num / np.maximum(den, 1e-6), 0.0)


def degrade_view(depth: np.ndarray, normal_cam: np.ndarray, K: np.ndarray, w2c: np.ndarray, points: np.ndarray,
                 rng: np.random.Generator, cfg: Degradation) -> tuple[np.ndarray, np.ndarray]:
    """One view's degraded, scale-corrected prior depth [H,W] and camera-frame normal [H,W,3]."""
    valid = depth > 0
    scale = float(np.exp(rng.uniform(-np.log(cfg.scale_range), np.log(cfg.scale_range))))
    d = _masked_blur(depth.astype(np.float64), valid, cfg.blur_px) * scale
    d *= 1 + cfg.depth_noise * rng.standard_normal(d.shape)
    d = np.where(valid, d, 0.0)
    d *= fit_depth_scale(d, K, w2c, points).scale
    n = _masked_blur(normal_cam.astype(np.float64), valid, cfg.blur_px)
    n += cfg.normal_noise * rng.standard_normal(n.shape)
    n /= np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-12)
    n = np.where(valid[..., None], n, 0.0)
    return d.astype(np.float32), n.astype(np.float32)


def write_realistic_priors(scene: Path, views: list, c2ws: np.ndarray, K: np.ndarray, points: np.ndarray,
                           rng: np.random.Generator, cfg: Realism = Realism()) -> None:
    """priors_raw/{depth,normal} (network-like), then priors/ through the import path of sugar2d-priors."""
    from sugar2d_method.priors.generate import generate_priors
    from sugar2d_method.priors.import_priors import ImportedPriors, ImportSettings

    raw = scene / "priors_raw"
    stems = [f"frame_{i:05d}" for i in range(len(views))]
    for kind in ("depth", "normal"):
        (raw / kind).mkdir(parents=True)
    for stem, view, c2w in zip(stems, views, c2ws):
        depth, normal = realistic_view(view.depth, view.normal @ c2w[:3, :3], rng, cfg)
        np.save(raw / "depth" / f"{stem}.npy", depth)
        np.save(raw / "normal" / f"{stem}.npy", normal)
    source = ImportedPriors(ImportSettings(raw / "depth", raw / "normal", depth_kind="relative"), stems)
    generate_priors(scene / "priors", source, [scene / "images" / f"{s}.png" for s in stems], np.repeat(K[None], len(stems), 0),
                    c2ws @ FLIP_YZ, points, 1.0)


def write_synth_priors(scene: Path, views: list, c2ws: np.ndarray, K: np.ndarray, mode: str, seed: int,
                       cfg: Degradation = Degradation()) -> None:
    """Write priors/depth and priors/normal for rendered `views` (depth, world normal) of `scene`."""
    points = np.asarray(o3d.io.read_point_cloud(str(scene / "sparse_pc.ply")).points)
    rng = np.random.default_rng(seed + 7919)
    if mode == "realistic":
        write_realistic_priors(scene, views, c2ws, K, points, rng)
        return
    for kind in ("depth", "normal"):
        (scene / "priors" / kind).mkdir(parents=True)
    for i, (view, c2w) in enumerate(zip(views, c2ws)):
        w2c = np.linalg.inv(c2w)
        normal_cam = view.normal @ c2w[:3, :3]  # world -> camera: R_w2c n = R_c2w^T n
        if mode == "gt":
            depth, normal = view.depth.astype(np.float32), normal_cam.astype(np.float32)
        else:
            depth, normal = degrade_view(view.depth, normal_cam, K, w2c, points, rng, cfg)
        np.save(scene / "priors" / "depth" / f"frame_{i:05d}.npy", depth)
        np.save(scene / "priors" / "normal" / f"frame_{i:05d}.npy", normal)
