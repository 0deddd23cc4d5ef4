"""One thin 3D Gaussian per triangle, bound to the (learnable) mesh vertices (paper §2.2; SuGaR).

mean = barycentric combination of the triangle's vertices (the centroid, weights 1/3); rotation =
the triangle frame: normal n = normalize((v1 − v0) × (v2 − v0)), b1 = normalize(v0 − v1),
b2 = n × b1, turned in the plane by a learnable unit complex number (c0, c1):
t1 = c0 b1 + c1 b2, t2 = −c1 b1 + c0 b2. Scales (s1, s2) along t1, t2 start at
min edge / (2√3) (SuGaR, one Gaussian per face); the third, along n, starts at `thickness`.
The rotation (as a quaternion) and scales are handed to `rasterize_gaussians`, so the Gaussians
follow their triangle as the vertices move and rotation/centre gradients reach the vertices.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor


def face_frames(vertices: Tensor, faces: Tensor, angle: Tensor) -> tuple[Tensor, Tensor]:
    """Centroids [F,3] and rotations [F,3,3] (columns t1, t2, n) of the triangles."""
    v0, v1, v2 = vertices[faces[:, 0]], vertices[faces[:, 1]], vertices[faces[:, 2]]
    n = torch.linalg.cross(v1 - v0, v2 - v0, dim=-1)
    n = n / n.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    b1 = v0 - v1
    b1 = b1 / b1.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    b2 = torch.linalg.cross(n, b1, dim=-1)
    c = angle / angle.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    t1 = c[:, :1] * b1 + c[:, 1:] * b2
    t2 = -c[:, 1:] * b1 + c[:, :1] * b2
    return (v0 + v1 + v2) / 3.0, torch.stack([t1, t2, n], dim=-1)


def vertex_normals(vertices: Tensor, faces: Tensor) -> Tensor:
    """Area-weighted unit vertex normals [V,3] (the sum of the incident faces' cross products);
    zero for a vertex without faces."""
    v0, v1, v2 = vertices[faces[:, 0]], vertices[faces[:, 1]], vertices[faces[:, 2]]
    cross = torch.linalg.cross(v1 - v0, v2 - v0, dim=-1)
    acc = torch.zeros_like(vertices).index_add_(0, faces.reshape(-1), cross.repeat_interleave(3, dim=0))
    return acc / acc.norm(dim=-1, keepdim=True).clamp_min(1e-20)


def initial_log_scales(vertices: Tensor, faces: Tensor, thickness: float) -> Tensor:
    """log of (min edge / (2√3), min edge / (2√3), thickness) per face (SuGaR's init, k = 1)."""
    v0, v1, v2 = vertices[faces[:, 0]], vertices[faces[:, 1]], vertices[faces[:, 2]]
    edges = torch.stack([(v1 - v0).norm(dim=-1), (v2 - v1).norm(dim=-1), (v0 - v2).norm(dim=-1)], dim=-1)
    s = (edges.min(dim=-1).values / (2 * math.sqrt(3))).clamp_min(1e-7)
    return torch.log(torch.stack([s, s, torch.full_like(s, thickness)], dim=-1))
