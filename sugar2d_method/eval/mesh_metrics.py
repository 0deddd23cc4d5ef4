"""Mesh-to-mesh accuracy, completeness, Chamfer, F-score and normal consistency.

Distances are exact point-to-surface distances (Open3D's BVH `RaycastingScene`) from
area-weighted samples of one mesh to the other mesh, so a mesh compared with itself scores 0
(sample-to-sample nearest neighbours would add a bias of half the sample spacing).

The signed offset is the systematic error: each predicted sample's distance to the GT surface,
positive outside (along the closest GT triangle's normal, so the GT mesh must be oriented outwards)
and negative inside; its median and the fraction inside are taken over the samples within 1% of
the diagonal (the surface, not the floaters). An unbiased reconstruction has median ≈ 0 and ≈ half
of its samples inside.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import open3d as o3d


def sample_surface(vertices: np.ndarray, faces: np.ndarray, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """n points [n,3] sampled uniformly by area on the triangles, with their unit face normals."""
    tri = vertices[faces]
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area = np.linalg.norm(cross, axis=1)
    if not area.sum() > 0:
        raise ValueError("mesh has zero surface area")
    idx = rng.choice(len(faces), size=n, p=area / area.sum())
    r1, r2 = rng.random(n), rng.random(n)
    s = np.sqrt(r1)
    w = np.stack([1 - s, s * (1 - r2), s * r2], 1)
    points = (tri[idx] * w[:, :, None]).sum(1)
    normals = cross[idx] / np.maximum(area[idx], 1e-30)[:, None]
    return points, normals


@dataclass
class MeshMetrics:
    accuracy: float  # mean distance of pred samples to the gt surface
    completeness: float  # mean distance of gt samples to the pred surface
    chamfer: float  # (accuracy + completeness) / 2
    precision_0_5: float  # fraction of pred samples within 0.5% of the GT bbox diagonal
    recall_0_5: float
    fscore_0_5: float
    precision_1: float  # same at 1% of the diagonal
    recall_1: float
    fscore_1: float
    normal_consistency: float  # mean |n . n_closest| of samples and their closest triangle, both directions
    diagonal: float  # GT bounding-box diagonal
    accuracy_rel: float  # the distances divided by the diagonal
    completeness_rel: float
    chamfer_rel: float
    samples: int
    signed_offset_median: float = float("nan")  # median signed distance of pred samples near the GT surface (negative = inside)
    signed_offset_median_rel: float = float("nan")  # the same / diagonal
    inside_fraction: float = float("nan")  # fraction of those samples inside the GT surface

    def as_dict(self) -> dict:
        return asdict(self)


def _fscore(p: float, r: float) -> float:
    return 0.0 if p + r == 0 else 2 * p * r / (p + r)


def surface_distances(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Distance [n] from each point to the triangle surface, the unit normal [n,3] of the closest
    triangle, and the signed distance [n] (negative behind that triangle's normal)."""
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(vertices.astype(np.float32)), o3d.core.Tensor(faces.astype(np.uint32)))
    closest = scene.compute_closest_points(o3d.core.Tensor(points.astype(np.float32)))
    offset = points - closest["points"].numpy().astype(np.float64)
    d = np.linalg.norm(offset, axis=1)
    tri = vertices[faces[closest["primitive_ids"].numpy().astype(np.int64)]]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n = n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-30)
    return d, n, np.where((offset * n).sum(1) < 0, -d, d)


def distance_to_surface(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distance [n] from each point to the triangle surface and the unit normal [n,3] of the
    closest triangle."""
    d, n, _ = surface_distances(points, vertices, faces)
    return d, n


def compare_meshes(gt_v: np.ndarray, gt_f: np.ndarray, pred_v: np.ndarray, pred_f: np.ndarray,
                   samples: int = 200000, seed: int = 0) -> MeshMetrics:
    """Area-weighted samples on both meshes, distances of each set to the other surface."""
    if len(pred_f) == 0:
        raise ValueError("predicted mesh has no triangles")
    if len(gt_f) == 0:
        raise ValueError("GT mesh has no triangles")
    rng = np.random.default_rng(seed)
    gp, gn = sample_surface(gt_v, gt_f, samples, rng)
    pp, pn = sample_surface(pred_v, pred_f, samples, rng)
    d_pg, n_pg, signed = surface_distances(pp, gt_v, gt_f)
    d_gp, n_gp = distance_to_surface(gp, pred_v, pred_f)
    diag = float(np.linalg.norm(gt_v.max(0) - gt_v.min(0)))
    acc, comp = float(d_pg.mean()), float(d_gp.mean())
    nc = 0.5 * (np.abs((pn * n_pg).sum(1)).mean() + np.abs((gn * n_gp).sum(1)).mean())
    out = {}
    for tag, frac in (("0_5", 0.005), ("1", 0.01)):
        p, r = float((d_pg < frac * diag).mean()), float((d_gp < frac * diag).mean())
        out.update({f"precision_{tag}": p, f"recall_{tag}": r, f"fscore_{tag}": _fscore(p, r)})
    near = signed[d_pg < 0.01 * diag]
    if len(near):
        out.update(signed_offset_median=float(np.median(near)), signed_offset_median_rel=float(np.median(near)) / diag,
                   inside_fraction=float((near < 0).mean()))
    return MeshMetrics(accuracy=acc, completeness=comp, chamfer=(acc + comp) / 2, normal_consistency=float(nc),
                       diagonal=diag, accuracy_rel=acc / diag, completeness_rel=comp / diag,
                       chamfer_rel=(acc + comp) / 2 / diag, samples=samples, **out)
