"""Per-camera consistency checks of an SfM reconstruction: the warnings of `sugar2d-process-data`.

A registered camera is reported as suspect when, against the median over the reconstruction,
- it sees few of the 3D points (< `few_points` × the median count of a camera's inliers, and fewer
  than `min_points`): its pose rests on few constraints;
- its observations reproject badly (mean error > `high_error` × the median and > 1 px);
- it sits far from the cameras it shares the most points with: the median distance to its
  `neighbours` most co-visible cameras is > `far` × the median of that distance over all cameras.
  A camera registered on a repeated texture (the same pattern matched at another place) is placed
  consistently with its wrong matches, so its reprojection error stays low; what gives it away is
  that the cameras it shares points with are not where it is.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Dict, List

import numpy as np


@dataclass
class CameraStats:
    name: str
    centre: np.ndarray  # [3] camera centre (world)
    points: int  # 3D points it observes (inliers)
    reprojection_px: float  # mean reprojection error of those observations
    covisible: Dict[str, int] = field(default_factory=dict)  # other camera -> 3D points both observe


@dataclass
class CheckConfig:
    few_points: float = 0.25  # suspect below this fraction of the median inlier count ...
    min_points: int = 100  # ... and below this many (COLMAP registers a camera from 30 inliers)
    high_error: float = 2.5  # suspect above this multiple of the median reprojection error (and 1 px)
    far: float = 3.0  # suspect above this multiple of the median distance to the co-visible cameras
    neighbours: int = 3  # the most co-visible cameras a camera is compared with


def neighbour_distance(cam: CameraStats, by_name: Dict[str, CameraStats], k: int) -> float:
    """Median distance from `cam` to its `k` most co-visible cameras (nan without any)."""
    best = sorted(cam.covisible.items(), key=lambda kv: -kv[1])[:k]
    d = [float(np.linalg.norm(cam.centre - by_name[n].centre)) for n, shared in best if shared > 0 and n in by_name]
    return float(np.median(d)) if d else float("nan")


def suspect_cameras(cams: List[CameraStats], cfg: CheckConfig = CheckConfig()) -> Dict[str, List[str]]:
    """Camera name -> the reasons it looks inconsistent (only suspect cameras are listed)."""
    if len(cams) < 3:
        return {}
    by_name = {c.name: c for c in cams}
    points = np.median([c.points for c in cams])
    error = np.median([c.reprojection_px for c in cams])
    dist = {c.name: neighbour_distance(c, by_name, cfg.neighbours) for c in cams}
    finite = [d for d in dist.values() if np.isfinite(d)]
    typical = float(np.median(finite)) if finite else float("nan")
    out: Dict[str, List[str]] = {}
    for c in cams:
        reasons = []
        if c.points < min(cfg.few_points * points, cfg.min_points):
            reasons.append(f"sees only {c.points} 3D points (median {points:.0f})")
        if c.reprojection_px > max(cfg.high_error * error, 1.0):
            reasons.append(f"reprojection error {c.reprojection_px:.2f} px (median {error:.2f})")
        if np.isfinite(dist[c.name]) and dist[c.name] > cfg.far * typical:
            reasons.append(f"{dist[c.name] / typical:.1f}x the usual distance from the cameras it shares points with")
        elif not np.isfinite(dist[c.name]):
            reasons.append("shares no 3D point with another camera")
        if reasons:
            out[c.name] = reasons
    return out


def camera_stats(rec) -> List[CameraStats]:
    """CameraStats of every registered image of a pycolmap.Reconstruction."""
    names = {i: rec.images[i].name for i in rec.reg_image_ids()}
    shared: Dict[int, Dict[int, int]] = {i: {} for i in names}
    for point in rec.points3D.values():
        ids = sorted({e.image_id for e in point.track.elements})
        for a in ids:
            for b in ids:
                if a != b and a in shared:
                    shared[a][b] = shared[a].get(b, 0) + 1
    stats = []
    for i, name in names.items():
        image = rec.images[i]
        errors = []
        for p2d in image.get_observation_points2D():
            xy = image.project_point(rec.points3D[p2d.point3D_id].xyz)
            if xy is not None:
                errors.append(float(np.linalg.norm(np.asarray(xy) - np.asarray(p2d.xy))))
        stats.append(CameraStats(name, np.asarray(image.projection_center()), int(image.num_points3D),
                                 float(np.mean(errors)) if errors else float("inf"),
                                 {names[j]: n for j, n in shared[i].items() if j in names}))
    return stats
