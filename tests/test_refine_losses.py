"""Stage-2 binding and mesh regularisers against closed forms."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from sugar2d_method.refine.binding import face_frames, initial_log_scales, vertex_normals
from sugar2d_method.refine.mesh_losses import laplacian_loss, mesh_topology, normal_consistency_loss
from sugar2d_method.refine.model import rotmat_to_quat
from rasterizer_cuda.reference.common import quat_to_rotmat
from tests.helpers import grid_plane


def _grid(n=6):
    v, f = grid_plane(n, 0.0, -1.0, 1.0)
    return torch.tensor(v, dtype=torch.float64), torch.tensor(f, dtype=torch.long)


def test_centres_follow_their_triangles_and_the_flat_axis_is_the_normal():
    v, f = _grid()
    v = v.clone().requires_grad_(True)
    angle = torch.randn(len(f), 2, dtype=torch.float64)
    means, R = face_frames(v, f, angle)
    torch.testing.assert_close(means, v[f].mean(dim=1))
    moved = v.detach() + torch.randn_like(v) * 0.05
    means2, R2 = face_frames(moved, f, angle)
    n = torch.linalg.cross(moved[f[:, 1]] - moved[f[:, 0]], moved[f[:, 2]] - moved[f[:, 0]], dim=-1)
    torch.testing.assert_close(R2[:, :, 2], n / n.norm(dim=-1, keepdim=True))
    bary = torch.linalg.lstsq(torch.stack([moved[f[:, 0]], moved[f[:, 1]], moved[f[:, 2]]], dim=2), means2[..., None]).solution
    torch.testing.assert_close(bary[..., 0], torch.full((len(f), 3), 1 / 3, dtype=torch.float64))
    torch.testing.assert_close(R2.transpose(1, 2) @ R2, torch.eye(3, dtype=torch.float64).expand(len(f), 3, 3))
    scales = torch.exp(initial_log_scales(moved, f, 1e-3))
    cov = (R2 * scales[:, None, :] ** 2) @ R2.transpose(1, 2)
    flat = R2[:, :, 2:3]
    torch.testing.assert_close((flat.transpose(1, 2) @ cov @ flat)[:, 0, 0], torch.full((len(f),), 1e-6, dtype=torch.float64))
    # gradients reach the vertices through centres and rotations
    means, R = face_frames(v, f, angle)
    (means.sum() + R[:, :, 2].pow(3).sum()).backward()
    assert v.grad is not None and v.grad.abs().sum() > 0


def test_vertex_normals_are_area_weighted_and_unit():
    # a flat grid: every normal is the plane's; a cube corner: the area-weighted mean of its faces
    v, f = _grid()
    n = vertex_normals(v, f)
    torch.testing.assert_close(n.abs(), torch.tensor([[0.0, 0.0, 1.0]], dtype=torch.float64).expand_as(n))
    v = torch.tensor([[0.0, 0, 0], [1.0, 0, 0], [0, 1.0, 0], [0, 0, 2.0], [5.0, 5, 5]], dtype=torch.float64)
    f = torch.tensor([[0, 2, 1], [0, 1, 3], [0, 3, 2]])  # faces of area 0.5, 1, 1 with normals -z, -y, -x
    n = vertex_normals(v, f)
    torch.testing.assert_close(n[0], -torch.tensor([2.0, 2.0, 1.0], dtype=torch.float64) / 3)
    assert float(n[4].norm()) == 0.0  # no faces


def test_initial_scales_are_suGaR_inradius():
    v = torch.tensor([[0.0, 0, 0], [2.0, 0, 0], [0, 3.0, 0]])
    s = torch.exp(initial_log_scales(v, torch.tensor([[0, 1, 2]]), 1e-3))[0]
    assert float(s[0]) == pytest.approx(2 / (2 * math.sqrt(3))) and float(s[2]) == pytest.approx(1e-3)


def test_laplacian_flat_grid_and_bump():
    v, f = _grid(8)  # 9x9 vertices on [-1, 1]^2
    topo = mesh_topology(f, len(v))
    centre = 40
    neighbours = topo.edge_dst[topo.edge_src == centre].tolist()
    assert int(topo.degree[centre]) == 6 and all(int(topo.degree[j]) == 6 for j in neighbours)
    flat = laplacian_loss(v, topo)  # only boundary vertices contribute (their umbrellas point inwards)
    bumped = v.clone()
    h = 0.3
    bumped[centre, 2] = h
    # closed form: the centre's umbrella is h, each of its 6 interior neighbours' is h / 6
    assert float(laplacian_loss(bumped, topo) - flat) == pytest.approx((h + 6 * h / 6) / len(v), rel=1e-9)
    boundary = [i for i in range(len(v)) if i % 9 in (0, 8) or i // 9 in (0, 8)]
    assert float(flat) > 0 and len(boundary) == 32


def test_normal_consistency_plane_and_fold():
    v, f = _grid(3)
    topo = mesh_topology(f, len(v))
    assert float(normal_consistency_loss(v, topo)) == pytest.approx(0.0, abs=1e-12)
    theta = 0.7
    pair_v = torch.tensor([[0.0, 0, 0], [1.0, 0, 0], [0.5, 1.0, 0], [0.5, -math.cos(theta), math.sin(theta)]],
                          dtype=torch.float64)
    pair_f = torch.tensor([[0, 1, 2], [1, 0, 3]])
    loss = normal_consistency_loss(pair_v, mesh_topology(pair_f, 4))
    # folding the second face up by theta out of the plane changes the dihedral by theta
    assert float(loss) == pytest.approx(1 - math.cos(theta), rel=1e-9)
    flipped = torch.tensor([[0, 1, 2], [0, 1, 3]])  # inconsistent winding: same value (orientation-free)
    assert float(normal_consistency_loss(pair_v, mesh_topology(flipped, 4))) == pytest.approx(1 - math.cos(theta))
    boundary_only = mesh_topology(torch.tensor([[0, 1, 2]]), 3)
    assert len(boundary_only.pair_lo) == 0


def test_degenerate_faces_and_isolated_vertices_are_guarded():
    v = torch.tensor([[0.0, 0, 0], [1, 0, 0], [2, 0, 0], [0, 1, 0], [5, 5, 5]], dtype=torch.float64, requires_grad=True)
    f = torch.tensor([[0, 1, 2], [0, 1, 3]])  # the first face is degenerate (collinear)
    topo = mesh_topology(f, 5)
    loss = normal_consistency_loss(v, topo) + laplacian_loss(v, topo)
    loss.backward()
    assert torch.isfinite(loss) and torch.isfinite(v.grad).all()
    assert v.grad[4].abs().sum() == 0  # the isolated vertex is not pulled to the origin


def test_rotmat_to_quat_round_trip():
    q = torch.randn(200, 4, dtype=torch.float64)
    q = q / q.norm(dim=1, keepdim=True)
    R = quat_to_rotmat(q)
    back = rotmat_to_quat(R)
    torch.testing.assert_close(quat_to_rotmat(back), R)
    assert np.isfinite(back.numpy()).all()
