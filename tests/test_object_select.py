"""Object-only meshes: crop radius/box, ground removal, face budget."""

from __future__ import annotations

import numpy as np
import open3d as o3d
import pytest

from sugar2d_method.mesh import object_select
from sugar2d_method.mesh.object_select import (GROUND_BAND, PLANE_TOLERANCE, CaptureGeometry, ObjectSelectConfig, ground_plane,
                                               resolve, select_object)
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


def test_the_ground_goes_around_the_object_not_under_it():
    """The object's base stays down to the plane's tolerance, and what stands on the ground beside
    it (a bump higher than the band) goes however many components are kept; a piece over the
    object stays."""
    bump = o3d.geometry.TriangleMesh.create_sphere(0.05, 10).translate((2.0, -0.97, 0.0))  # rises 0.08 above the ground
    piece = o3d.geometry.TriangleMesh.create_sphere(0.1, 10).translate((0.0, 1.3, 0.0))
    out = select_object(_scene(blob=False) + bump + piece, ObjectSelectConfig(remove_ground=True), GEOMETRY, IDENTITY,
                        components=3)
    v = np.asarray(out.vertices)
    base = (v[:, 1] + 1.0)[np.abs(np.linalg.norm(v, axis=1) - 1.0) < 0.02].min()  # the sphere's lowest vertex left
    assert PLANE_TOLERANCE * GEOMETRY.radius < base < GROUND_BAND * GEOMETRY.radius
    assert v[:, 0].max() < 1.01  # the bump is gone
    sphere = o3d.geometry.TriangleMesh.create_sphere(1.0, 40)
    heights = np.asarray(sphere.vertices)[np.asarray(sphere.triangles)][:, :, 1] + 1.0
    assert len(out.triangles) == (heights > PLANE_TOLERANCE * GEOMETRY.radius).all(1).sum() + len(piece.triangles)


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


def _forward_rig(n: int = 12) -> np.ndarray:
    """OpenCV cameras on a line, all looking down +z (a walk-through / forward-facing capture)."""
    c2ws = np.repeat(np.eye(4)[None], n, axis=0)
    c2ws[:, 0, 3] = np.linspace(-5.0, 5.0, n)
    c2ws[:, 2, 3] = -6.0
    return c2ws


def test_object_only_auto_keeps_the_object_of_an_object_capture():
    assert GEOMETRY.object_capture and GEOMETRY.converging == 1.0
    out = select_object(_scene(), ObjectSelectConfig(object_only="auto"), GEOMETRY, IDENTITY, components=2)
    assert _sphere_only(out)  # ground and far blob gone
    cfg, note = resolve(ObjectSelectConfig(object_only="auto"), GEOMETRY)
    assert cfg.radius == 1.0 and cfg.remove_ground and cfg.object_only == "off" and "object only" in note
    # an explicit radius is kept, "on" does the same without the test
    assert resolve(ObjectSelectConfig(object_only="on", radius=0.5), GEOMETRY)[0].radius == 0.5


def test_object_only_auto_leaves_other_captures_whole():
    forward = CaptureGeometry.from_cameras(_forward_rig())
    assert not forward.object_capture
    mesh = _scene(blob=False)
    assert select_object(mesh, ObjectSelectConfig(object_only="auto"), forward, IDENTITY) is mesh
    assert "not an object capture" in resolve(ObjectSelectConfig(object_only="auto"), forward)[1]
    # off: untouched whatever the capture; on: cropped even here
    assert select_object(mesh, ObjectSelectConfig(object_only="off"), GEOMETRY, IDENTITY) is mesh
    assert resolve(ObjectSelectConfig(object_only="on"), forward)[0].remove_ground
    with pytest.raises(ValueError, match="object_only expected auto, on or off"):
        resolve(ObjectSelectConfig(object_only="maybe"), GEOMETRY)


def test_an_object_only_mesh_gets_the_face_budget_unless_one_is_given(monkeypatch):
    assert resolve(ObjectSelectConfig(object_only="auto"), GEOMETRY)[0].target_faces == object_select.OBJECT_FACES
    assert resolve(ObjectSelectConfig(object_only="on", target_faces=0), GEOMETRY)[0].target_faces == 0  # keep all
    assert resolve(ObjectSelectConfig(object_only="on", target_faces=1234), GEOMETRY)[0].target_faces == 1234
    # the whole scene (off, or auto on another capture) keeps every face
    assert resolve(ObjectSelectConfig(), GEOMETRY)[0].target_faces == 0
    assert resolve(ObjectSelectConfig(object_only="auto"), CaptureGeometry.from_cameras(_forward_rig()))[0].target_faces == 0
    monkeypatch.setattr(object_select, "OBJECT_FACES", 500)
    whole = select_object(_scene(), ObjectSelectConfig(object_only="auto", target_faces=0), GEOMETRY, IDENTITY)
    budget = select_object(_scene(), ObjectSelectConfig(object_only="auto"), GEOMETRY, IDENTITY)
    assert len(whole.triangles) > 500 >= len(budget.triangles) > 0 and _sphere_only_loose(budget)
    assert "at most 500 faces" in resolve(ObjectSelectConfig(object_only="auto"), GEOMETRY)[1]
