"""Per-camera consistency checks of an SfM reconstruction (`sugar2d_method/data/sfm_checks.py`)."""

from __future__ import annotations

import numpy as np

from sugar2d_method.data.sfm_checks import CameraStats, suspect_cameras


def ring(n: int = 12) -> list[CameraStats]:
    """Cameras on a circle of radius 3, each sharing points with its two neighbours on each side."""
    cams = []
    for i in range(n):
        a = 2 * np.pi * i / n
        covisible = {f"c{(i + k) % n}": 200 - 50 * abs(k) for k in (-2, -1, 1, 2)}
        cams.append(CameraStats(f"c{i}", np.array([3 * np.cos(a), 3 * np.sin(a), 0.0]), 400 + 7 * i, 0.4 + 0.01 * i, covisible))
    return cams


def test_a_consistent_rig_has_no_suspects():
    assert suspect_cameras(ring()) == {}


def test_few_points_and_a_high_error_are_reported():
    cams = ring()
    cams[3].points = 60
    cams[7].reprojection_px = 2.5
    out = suspect_cameras(cams)
    assert set(out) == {"c3", "c7"}
    cams[3].points = 120  # few against the median, but enough to pin a pose
    assert set(suspect_cameras(cams)) == {"c7"}
    assert "sees only 60 3D points" in out["c3"][0] and "reprojection error 2.50 px" in out["c7"][0]


def test_a_camera_placed_away_from_the_cameras_it_shares_points_with_is_reported():
    # registered on a repeated texture: consistent with its (wrong) matches, so its error stays
    # low, but its co-visible cameras are on the other side of the rig
    cams = ring()
    cams[5].centre = -cams[5].centre
    out = suspect_cameras(cams)
    assert list(out) == ["c5"] and "usual distance" in out["c5"][0]


def test_too_few_cameras_to_compare():
    assert suspect_cameras(ring()[:2]) == {}
