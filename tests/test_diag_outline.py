"""The measuring helpers of benchmarks/diag_outline.py: the far side of a depth step (not of a surface
seen at a grazing angle) and the rendered outline's displacement against a mask."""

import numpy as np
import pytest

from tests.helpers import benchmark_script

pytest.importorskip("open3d")
diag = benchmark_script("diag_outline")


def test_far_side_of_a_step_not_of_a_ramp():
    step = np.full((8, 12), 2.0)
    step[:, :6] = 1.0  # an occluder at depth 1 in front of a wall at 2
    far = diag.far_side_of_jumps(step, jump=0.1, k=1, step_ratio=4.0)
    assert far[:, 6].all() and far.sum() == 8  # only the wall's first column beside the occluder
    ramp = np.tile(1.0 + 0.3 * np.arange(12), (8, 1))  # a surface seen at a grazing angle: 0.3 per pixel
    assert diag.far_side_of_jumps(ramp, jump=0.1, k=1, step_ratio=0.0)[:, 1:].all()  # every drop counts
    assert not diag.far_side_of_jumps(ramp, jump=0.1, k=1, step_ratio=4.0)[:, :-1].any()  # no step (the image's edge ends the ramp)


def test_outline_displacement_sign():
    mask = np.zeros((20, 20), bool)
    mask[5:15, 5:15] = True
    gt = np.where(mask, 1.0, 3.0)
    shrunk = gt.copy()
    shrunk[5, 5:15] = 3.0  # the object's top row rendered as the background behind it
    missing, extra, length = diag.outline_counts(shrunk, gt, mask, fx=100.0, tol=10.0, band=3)
    assert (missing, extra) == (10, 0) and length == 36
    grown = gt.copy()
    grown[4, 5:15] = 1.0  # a row of background rendered at the object's depth
    assert diag.outline_counts(grown, gt, mask, fx=100.0, tol=10.0, band=3)[:2] == (0, 10)
