"""Object-only meshes: crop radius/box, ground removal, face budget."""

from __future__ import annotations

import numpy as np
import open3d as o3d
import pytest

from sugar2d_method.mesh.object_select import CaptureGeometry, ObjectSelectConfig, ground_plane, select_object
from sugar2d_method.synth.cameras import hemisphere_cameras


def _scene(ground: bool = True, blob: bool = True, wall: bool = False) -> o3d.geometry.TriangleMesh:
    """A unit sphere standing on a ground plane (y = -1) with a far blob and optionally a wall."""
    mesh = o3d.geometry.TriangleMesh.create_sphere(1.0, 40)
    if ground:
        plane = o3d.geometry.TriangleMesh.create_box(8.0, 0.001, 8.0).translate((-4.0, -1.0005, -4.0))
        mesh += plane.subdivide_midpoint(6)
    if blob:
        mesh += o3d.geometry.TriangleMesh.create_sphere(0.5, 20).translate((0.0, 0.0, -9.0))
    if wall:
        mesh += o3d.geometry.TriangleMesh.create_box(8.0, 6.0, 0.001).translate((-4.0, -1.0, -3.0)).subdivide_midpoint(6)
    return mesh


GEOMETRY = CaptureGeometry.from_cameras(hemisphere_cameras(12, 3.0, 75.0, (5.0, 60.0), np.random.default_rng(0)))
IDENTITY = lambda v: v  # noqa: E731


def _sphere_only(mesh: o3d.geometry.TriangleMesh) -> bool:
    r = np.linalg.norm(np.asarray(mesh.vertices), axis=1)
    return bool(np.all(np.abs(r - 1.0) < 0.02))


def test_capture_geometry_from_cameras():
    assert np.linalg.norm(GEOMETRY.focus) < 0.1 and GEOMETRY.radius == pytest.approx(3.0, rel=0.05)
    assert GEOMETRY.up @ np.array([0.0, 1.0, 0.0]) > 0.95


def test_ground_and_far_background_go_the_object_stays():
    mesh = _scene()
    assert ground_plane(mesh, GEOMETRY) is not None
    out = select_object(mesh, ObjectSelectConfig(remove_ground=True), GEOMETRY, IDENTITY, components=1)
    assert _sphere_only(out) and len(out.triangles) > 0.95 * len(o3d.geometry.TriangleMesh.create_sphere(1.0, 40).triangles)
    far = select_object(_scene(ground=False), ObjectSelectConfig(radius=1.0), GEOMETRY, IDENTITY, components=2)
    assert _sphere_only(far)  # the blob at distance 9 > 1 x R (= 3) is cropped, however many components are kept


def test_a_wall_or_no_plane_is_not_taken_for_the_ground():
    assert ground_plane(_scene(ground=False, blob=False), GEOMETRY) is None
    assert ground_plane(_scene(ground=False, blob=False, wall=True), GEOMETRY) is None  # vertical: not a ground
    mesh = _scene(ground=False, blob=False)
    out = select_object(mesh, ObjectSelectConfig(remove_ground=True), GEOMETRY, IDENTITY)
    assert len(out.triangles) == len(mesh.triangles)


def test_box_in_the_data_frame_and_face_budget():
    shift = np.array([10.0, 0.0, 0.0])  # the data's frame is the mesh frame moved by +10 in x
    box = (9.0, -0.5, -2.0, 12.0, 2.0, 2.0)  # the sphere's upper part, in data coordinates
    out = select_object(_scene(), ObjectSelectConfig(box=box), GEOMETRY, lambda v: v + shift)
    v = np.asarray(out.vertices)
    assert _sphere_only(out) and v[:, 1].min() >= -0.5
    small = select_object(_scene(), ObjectSelectConfig(remove_ground=True, target_faces=500), GEOMETRY, IDENTITY)
    assert 0 < len(small.triangles) <= 500 and _sphere_only_loose(small)


def _sphere_only_loose(mesh) -> bool:
    r = np.linalg.norm(np.asarray(mesh.vertices), axis=1)
    return bool(np.all(np.abs(r - 1.0) < 0.1))


def test_bad_settings():
    with pytest.raises(ValueError, match="min < max"):
        select_object(_scene(), ObjectSelectConfig(box=(1, 1, 1, 0, 2, 2)), GEOMETRY, IDENTITY)
    with pytest.raises(ValueError, match="left no triangles"):
        select_object(_scene(), ObjectSelectConfig(radius=0.01), GEOMETRY, IDENTITY)
    mesh = _scene()
    assert select_object(mesh, ObjectSelectConfig(), GEOMETRY, IDENTITY) is mesh  # all off: untouched
