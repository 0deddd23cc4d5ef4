"""DTU-like cameras: a frontal sector of a sphere above the ground, all looking at the object."""

from __future__ import annotations

import numpy as np


def look_at(center: np.ndarray, target: np.ndarray, up: np.ndarray) -> np.ndarray:
    """OpenCV camera-to-world [4,4] (x right, y down, z towards the target)."""
    z = target - center
    z = z / np.linalg.norm(z)
    x = np.cross(z, up)
    x = x / np.linalg.norm(x)
    y = np.cross(z, x)
    c2w = np.eye(4)
    c2w[:3, 0], c2w[:3, 1], c2w[:3, 2], c2w[:3, 3] = x, y, z, center
    return c2w


def hemisphere_cameras(n: int, distance: float, azimuth_deg: float, elevation_deg: tuple[float, float],
                       rng: np.random.Generator) -> np.ndarray:
    """n OpenCV camera-to-world matrices [n,4,4] at `distance` from the origin, spread evenly
    (area-uniform, golden-ratio azimuths) over azimuths within ±`azimuth_deg` of the front (+z)
    and elevations in `elevation_deg` above the ground plane (world +y is up), with a small seeded
    jitter; all look at the origin."""
    lo, hi = np.sin(np.radians(elevation_deg[0])), np.sin(np.radians(elevation_deg[1]))
    golden = (np.sqrt(5.0) - 1) / 2
    out = np.empty((n, 4, 4))
    for i in range(n):
        elev = np.arcsin(lo + (hi - lo) * (i + 0.5) / n)
        az = np.radians(azimuth_deg) * (2 * ((i * golden) % 1.0) - 1)
        d = np.array([np.cos(elev) * np.sin(az), np.sin(elev), np.cos(elev) * np.cos(az)])
        d = d + rng.normal(scale=0.01, size=3)
        out[i] = look_at(distance * d / np.linalg.norm(d), np.zeros(3), np.array([0.0, 1.0, 0.0]))
    return out
