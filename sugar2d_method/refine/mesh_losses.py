"""Mesh regularisers of the refinement (paper §2.2: Lr = Lp + 5.0 L_lap + 0.1 L_nc), pure PyTorch.

Same definitions as pytorch3d's `mesh_laplacian_smoothing(method="uniform")` and
`mesh_normal_consistency`, with the topology (unique edges, face pairs per edge) computed once:
- L_lap = (1/V) Σ_i ‖(1/deg i) Σ_{j∈N(i)} v_j − v_i‖₂ (not squared). Vertices without neighbours
  are left out (pytorch3d would pull them to the world origin).
- L_nc = mean over pairs of faces sharing an edge of 1 − cos(n0, n1), with n0, n1 built from the
  sorted edge and the two opposite vertices (orientation-free, as pytorch3d); boundary edges give
  no pair, an edge with k faces gives C(k, 2). Degenerate faces: |n| is clamped at 1e-12 before
  the division, so a zero-area face contributes 1 − 0 and no NaN.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import combinations

import numpy as np
import torch
from torch import Tensor


@dataclass
class MeshTopology:
    edge_src: Tensor  # [2E] directed edge sources (both directions of every unique edge)
    edge_dst: Tensor  # [2E]
    degree: Tensor  # [V] number of unique neighbours
    pair_lo: Tensor  # [P] sorted shared edge (lo < hi) of each face pair
    pair_hi: Tensor  # [P]
    pair_a: Tensor  # [P] opposite vertex in the first face
    pair_b: Tensor  # [P] opposite vertex in the second face


def mesh_topology(faces: np.ndarray | Tensor, num_vertices: int) -> MeshTopology:
    """Unique edges and face pairs of a triangle list [F,3] (computed once, kept as index tensors)."""
    f = np.asarray(faces.cpu() if isinstance(faces, Tensor) else faces, dtype=np.int64).reshape(-1, 3)
    inc = np.concatenate([f[:, [0, 1, 2]], f[:, [1, 2, 0]], f[:, [2, 0, 1]]])  # (edge a, edge b, opposite)
    lo, hi = np.minimum(inc[:, 0], inc[:, 1]), np.maximum(inc[:, 0], inc[:, 1])
    keep = lo != hi
    lo, hi, opp = lo[keep], hi[keep], inc[keep, 2]
    edges = np.unique(np.stack([lo, hi], axis=1), axis=0)
    degree = np.bincount(edges.ravel(), minlength=num_vertices)
    order = np.lexsort((hi, lo))
    lo, hi, opp = lo[order], hi[order], opp[order]
    starts = np.flatnonzero(np.r_[True, (lo[1:] != lo[:-1]) | (hi[1:] != hi[:-1])])
    ends = np.r_[starts[1:], len(lo)]
    pairs = [(lo[s], hi[s], opp[i], opp[j]) for s, e in zip(starts, ends) if e - s > 1
             for i, j in combinations(range(s, e), 2)]
    p = np.array(pairs, dtype=np.int64).reshape(-1, 4)
    t = lambda a: torch.as_tensor(np.ascontiguousarray(a), dtype=torch.long)  # noqa: E731
    return MeshTopology(t(np.r_[edges[:, 0], edges[:, 1]]), t(np.r_[edges[:, 1], edges[:, 0]]), t(degree),
                        t(p[:, 0]), t(p[:, 1]), t(p[:, 2]), t(p[:, 3]))


def laplacian_loss(vertices: Tensor, topo: MeshTopology) -> Tensor:
    """Uniform Laplacian smoothing (mean L2 norm of the umbrella vector over connected vertices)."""
    acc = torch.zeros_like(vertices).index_add_(0, topo.edge_src.to(vertices.device), vertices[topo.edge_dst.to(vertices.device)])
    deg = topo.degree.to(vertices.device)
    connected = deg > 0
    lap = acc[connected] / deg[connected, None].to(vertices.dtype) - vertices[connected]
    return lap.norm(dim=-1).sum() / len(vertices)


def normal_consistency_loss(vertices: Tensor, topo: MeshTopology) -> Tensor:
    """Mean 1 − cos between the two faces of every face pair sharing an edge (0 if there are none)."""
    if len(topo.pair_lo) == 0:
        return vertices.sum() * 0
    dev = vertices.device
    v0, v1 = vertices[topo.pair_lo.to(dev)], vertices[topo.pair_hi.to(dev)]
    a, b = vertices[topo.pair_a.to(dev)], vertices[topo.pair_b.to(dev)]
    n0 = torch.linalg.cross(v1 - v0, a - v0, dim=-1)
    n1 = torch.linalg.cross(b - v0, v1 - v0, dim=-1)
    cos = (n0 * n1).sum(-1) / (n0.norm(dim=-1).clamp_min(1e-12) * n1.norm(dim=-1).clamp_min(1e-12))
    return (1 - cos).mean()
