"""sugar2d-eval mesh / oracle, TSDF fusion and clean-up on meshes with known answers."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import open3d as o3d
import pytest

from sugar2d_method.eval.mesh_metrics import compare_meshes
from sugar2d_method.eval.oracle import oracle
from sugar2d_method.mesh.cleanup import SEEN_DENSITY, SeenBy, keep_largest_components, seen_pixels
from sugar2d_method.mesh.tsdf import TSDFConfig, TSDFFusion, TSDFSettings, fuse, resolve_settings
from sugar2d_method.synth.scene import SynthConfig, write_scene
from tests.helpers import grid_plane




def sphere(r: float):
    m = o3d.geometry.TriangleMesh.create_sphere(radius=r, resolution=60)
    return np.asarray(m.vertices), np.asarray(m.triangles)


def test_mesh_against_itself():
    v, f = sphere(1.0)
    m = compare_meshes(v, f, v, f, samples=100000)
    assert m.chamfer < 2e-3 * m.diagonal
    assert m.fscore_0_5 == 1.0 and m.fscore_1 == 1.0
    assert m.normal_consistency > 0.999


def test_known_offset_of_a_plane():
    v, f = grid_plane(20, 0.0, 0.0, 1.0)
    shifted = v + np.array([0, 0, 0.01])
    m = compare_meshes(v, f, shifted, f, samples=100000)
    assert m.accuracy == pytest.approx(0.01, rel=0.02)
    assert m.completeness == pytest.approx(0.01, rel=0.02)
    # thresholds: 0.5% and 1% of the diagonal sqrt(2): 0.0071 < 0.01 < 0.0141
    assert m.fscore_0_5 == 0.0 and m.fscore_1 == 1.0
    assert m.chamfer_rel == pytest.approx(0.01 / np.sqrt(2), rel=0.02)


def test_known_scale_of_a_sphere():
    v, f = sphere(1.0)
    v2, f2 = sphere(1.05)
    m = compare_meshes(v, f, v2, f2, samples=100000)
    assert m.accuracy == pytest.approx(0.05, rel=0.03) and m.completeness == pytest.approx(0.05, rel=0.03)


def test_signed_offset_tells_inside_from_outside():
    v, f = sphere(1.0)
    for r, sign in ((0.995, -1), (1.005, 1)):
        v2, f2 = sphere(r)
        m = compare_meshes(v, f, v2, f2, samples=50000)
        # the tessellated sphere of radius r lies |1 - r| from the other one, on the side of its sign
        assert m.signed_offset_median == pytest.approx(sign * 0.005, abs=1e-3)
        assert m.inside_fraction == (1.0 if sign < 0 else 0.0)
        assert m.signed_offset_median_rel == pytest.approx(m.signed_offset_median / m.diagonal)
    itself = compare_meshes(v, f, v, f, samples=50000)
    assert abs(itself.signed_offset_median) < 1e-5


def test_noise_lowers_normal_consistency_not_much_distance():
    v, f = sphere(1.0)
    rng = np.random.default_rng(0)
    noisy = v + rng.normal(scale=0.003, size=v.shape)
    m = compare_meshes(v, f, noisy, f, samples=100000)
    assert 0.001 < m.accuracy < 0.004
    assert m.normal_consistency < 0.99


def test_cleanup_removes_planted_islands():
    big = o3d.geometry.TriangleMesh.create_sphere(radius=1.0, resolution=30)
    island = o3d.geometry.TriangleMesh.create_tetrahedron(radius=0.05).translate((3, 0, 0))
    island2 = o3d.geometry.TriangleMesh.create_box(0.1, 0.1, 0.1).translate((-3, 0, 0))
    out = keep_largest_components(big + island + island2)
    assert len(out.triangles) == len(big.triangles)
    assert np.asarray(out.vertices)[:, 0].max() < 1.01
    two = keep_largest_components(big + big.translate((5, 0, 0), relative=True) + island, count=2)
    assert len(two.triangles) == 2 * len(big.triangles)


def test_cleanup_keeps_the_components_the_views_see():
    """With cameras, a piece cut off from the surface that a view sees stays; a shell hidden inside
    the surface, a piece outside every view, one seen by a few pixels only and a sliver below
    min_triangles go."""
    ball = lambda r, c, res=12: o3d.geometry.TriangleMesh.create_sphere(radius=r, resolution=res).translate(c)  # noqa: E731
    big, piece = ball(1.0, (0, 0, 0), 30), ball(0.2, (1.5, 0, 0))
    hidden, outside, far = ball(0.3, (0, 0, 0)), ball(0.2, (10, 0, 0)), ball(0.5, (15, 10, 45))
    sliver = o3d.geometry.TriangleMesh.create_tetrahedron(radius=0.05).translate((-1.5, 0, 0))
    mesh = big + piece + hidden + outside + far + sliver
    K = np.array([[100.0, 0, 64], [0, 100.0, 48], [0, 0, 1]])
    w2c = np.eye(4)
    w2c[2, 3] = 5.0  # at z = -5 looking along +z
    camera = (K, w2c, 96, 128)
    labels, sizes, _ = mesh.cluster_connected_triangles()
    hits = seen_pixels(mesh, np.asarray(labels), len(sizes), [camera])
    per_triangle = hits / np.asarray(sizes)
    assert hits[4] > 0 and per_triangle[4] < SEEN_DENSITY * per_triangle[0] < per_triangle[1]  # far: seen, sparsely
    assert hits[2] == hits[3] == 0
    largest = keep_largest_components(mesh)
    assert len(largest.triangles) == len(big.triangles)
    seen_by = SeenBy([camera])
    seen = keep_largest_components(mesh, seen_by=seen_by)
    assert len(seen.triangles) == len(big.triangles) + len(piece.triangles)
    v = np.asarray(seen.vertices)
    assert v[:, 0].max() == pytest.approx(1.7, abs=1e-6) and np.linalg.norm(v, axis=1).min() > 0.9
    assert seen_by.floor == pytest.approx(SEEN_DENSITY * per_triangle[0])  # recorded for a later clean-up


def test_a_later_cleanup_judges_pieces_by_the_first_ones_floor():
    """After a crop, the largest component is a denser one than the first clean-up's: a piece seen
    as densely as the first clean-up asked stays (a fresh clean-up of the cropped mesh drops it)."""
    ball = lambda r, c, res=12: o3d.geometry.TriangleMesh.create_sphere(radius=r, resolution=res).translate(c)  # noqa: E731
    near = ball(0.6, (0, 0, 0), 30)  # the object, seen densely
    wall = o3d.geometry.TriangleMesh.create_box(6.0, 2.0, 0.01).translate((-3.0, 1.5, 15.0)).subdivide_midpoint(6)  # far, sparsely
    pieces = [ball(0.1, (x, 0.7, 0), 20) for x in (-0.9, 0.9)]  # small pieces beside the object, finely triangulated
    K = np.array([[100.0, 0, 64], [0, 100.0, 48], [0, 0, 1]])
    w2c = np.eye(4)
    w2c[2, 3] = 5.0
    camera = (K, w2c, 96, 128)
    mesh = wall + near + pieces[0] + pieces[1]
    labels, sizes, _ = mesh.cluster_connected_triangles()
    per_triangle = seen_pixels(mesh, np.asarray(labels), len(sizes), [camera]) / np.asarray(sizes)
    assert per_triangle[0] * SEEN_DENSITY < per_triangle[2] < per_triangle[1] * SEEN_DENSITY  # between the two floors
    seen_by = SeenBy([camera])
    first = keep_largest_components(mesh, seen_by=seen_by)
    assert len(first.triangles) == len(mesh.triangles)
    cropped = o3d.geometry.TriangleMesh(first)  # the object crop: the wall goes
    cropped.remove_triangles_by_mask(np.asarray(cropped.vertices)[np.asarray(cropped.triangles)][:, :, 2].max(1) > 10)
    kept = keep_largest_components(cropped, seen_by=seen_by)
    fresh = keep_largest_components(cropped, seen_by=SeenBy([camera]))
    assert len(kept.triangles) == len(near.triangles) + 2 * len(pieces[0].triangles)
    assert len(fresh.triangles) == len(near.triangles)


@pytest.fixture(scope="module")
def small_scene(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("oracle") / "bunny"
    write_scene(out, SynthConfig(views=16, width=128, height=96))
    return out


def test_oracle_recovers_the_visible_surface(small_scene):
    m, settings, mesh = oracle(small_scene, samples=50000)
    assert settings.sdf_trunc == pytest.approx(5 * settings.voxel_size)
    assert settings.depth_trunc == pytest.approx(6.0, rel=0.02)  # 2 x camera distance (3 object radii)
    assert m.precision_1 > 0.99 and m.fscore_1 > 0.85
    assert m.chamfer_rel < 0.01


def test_oracle_keeps_an_object_its_ground_does_not_touch(tmp_path, monkeypatch):
    # an object lying on the ground need not share a component with it: the fused GT is cut just above
    # the ground (below the evaluation's crop), so the largest component is the ground alone
    import sugar2d_method.eval.oracle as oracle_module

    scene = tmp_path / "ground"
    write_scene(scene, SynthConfig(views=12, width=96, height=72, background="plane"))
    ground_y = json.loads((scene / "transforms.json").read_text())["sugar2d_synth"]["ground"]["y"]
    real_fuse = oracle_module.fuse

    def fuse_cut(views, settings):
        mesh = real_fuse(views, settings)
        y = np.asarray(mesh.vertices)[np.asarray(mesh.triangles)][:, :, 1]
        mesh.remove_triangles_by_mask(((y > ground_y + 0.005) & (y < ground_y + 0.02)).any(axis=1))
        return mesh

    monkeypatch.setattr(oracle_module, "fuse", fuse_cut)
    m, _, mesh = oracle(scene, samples=20000)
    assert len(np.unique(np.asarray(mesh.cluster_connected_triangles()[0]))) >= 2
    assert m.fscore_1 > 0.9


def test_cli_oracle_reports_its_signed_offset_in_pixels(small_scene):
    exe = str(Path(sys.executable).parent / "sugar2d-eval")
    out = subprocess.run([exe, "oracle", str(small_scene), "--samples", "20000", "--json", "-"], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    r = json.loads(out.stdout)
    assert r["signed_offset_median_px"] == pytest.approx(r["signed_offset_median"] / r["pixel_size"])
    assert abs(r["signed_offset_median_px"]) < 0.25  # exact depth: no systematic offset


def test_tsdf_empty_result_is_an_error():
    K = np.array([[50.0, 0, 16], [0, 50.0, 12], [0, 0, 1]])
    settings = TSDFSettings(voxel_size=0.01, sdf_trunc=0.05, depth_trunc=1.0, weight_threshold=1.0)
    far = [(np.full((24, 32), 5.0, np.float32), np.zeros((24, 32, 3), np.uint8), K, np.eye(4))]
    with pytest.raises(ValueError, match="TSDF fusion"):
        fuse(far, settings)


def test_tsdf_of_a_plane_is_flat():
    K = np.array([[50.0, 0, 16], [0, 50.0, 12], [0, 0, 1]])
    views = []
    for dx in (-0.1, 0.0, 0.1):
        w2c = np.eye(4)
        w2c[0, 3] = dx
        views.append((np.full((24, 32), 1.0, np.float32), np.full((24, 32, 3), 128, np.uint8), K, w2c))
    settings = resolve_settings(TSDFConfig(voxel_size=0.01, depth_trunc=3.0), np.stack([np.linalg.inv(v[3]) for v in views]))
    mesh = fuse(views, settings)
    z = np.asarray(mesh.vertices)[:, 2]
    assert np.abs(z - 1.0).max() < 0.01


def test_cli_mesh_json_and_bad_input(tmp_path):
    v, f = sphere(1.0)
    m = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(v), o3d.utility.Vector3iVector(f))
    o3d.io.write_triangle_mesh(str(tmp_path / "a.ply"), m)
    exe = str(Path(sys.executable).parent / "sugar2d-eval")
    out = subprocess.run([exe, "mesh", "--gt", str(tmp_path / "a.ply"), "--pred", str(tmp_path / "a.ply"),
                          "--samples", "20000", "--json", str(tmp_path / "m.json")], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert "Chamfer" in out.stdout
    data = json.loads((tmp_path / "m.json").read_text())
    assert data["fscore_1"] == 1.0 and data["samples"] == 20000
    (tmp_path / "empty.ply").write_text("ply\nformat ascii 1.0\nelement vertex 0\nend_header\n")
    bad = subprocess.run([exe, "mesh", "--gt", str(tmp_path / "a.ply"), "--pred", str(tmp_path / "empty.ply")], capture_output=True, text=True)
    assert bad.returncode == 2 and bad.stderr.strip().splitlines()[-1].startswith("sugar2d-eval: error: --pred:")
    missing = subprocess.run([exe, "oracle", str(tmp_path)], capture_output=True, text=True)
    assert missing.returncode == 2 and "transforms.json not found" in missing.stderr


def test_tsdf_skips_a_view_whose_few_pixels_touch_no_block():
    settings = TSDFSettings(voxel_size=0.01, sdf_trunc=0.05, depth_trunc=3.0, weight_threshold=0.5)
    fusion = TSDFFusion(settings)
    K = np.array([[50.0, 0, 32], [0, 50.0, 24], [0, 0, 1]])
    sparse = np.zeros((48, 64), np.float32)
    sparse[1, 1] = 2.0  # one valid pixel, off open3d's sampling grid
    fusion.integrate(sparse, np.zeros((48, 64, 3), np.uint8), K, np.eye(4))
    fusion.integrate(np.full((48, 64), 2.0, np.float32), np.zeros((48, 64, 3), np.uint8), K, np.eye(4))
    assert fusion.views >= 1 and len(fusion.extract().triangles) > 0
