"""DBSCAN pruning keeps the dense object and drops planted floaters."""

from __future__ import annotations

import numpy as np

from sugar2d_method.stage1.pruning import dbscan_applies, dbscan_keep_mask


def test_dbscan_keeps_the_surface_and_drops_islands():
    rng = np.random.default_rng(0)
    blob = rng.normal(size=(3000, 3))
    blob = blob / np.linalg.norm(blob, axis=1, keepdims=True) + rng.normal(scale=0.005, size=(3000, 3))  # a surface
    island = rng.normal(scale=0.02, size=(40, 3)) + np.array([3.0, 0, 0])  # a small dense floater cluster
    stray = rng.uniform(-4, 4, size=(30, 3))
    stray = stray[np.linalg.norm(stray, axis=1) > 2.0]
    points = np.concatenate([blob, island, stray])
    keep, eps = dbscan_keep_mask(points, k=4, percentile=90.0)
    assert eps > 0
    assert keep[:3000].mean() > 0.97
    assert not keep[3000:].any()


def test_dbscan_on_tiny_sets_keeps_everything():
    keep, _ = dbscan_keep_mask(np.zeros((3, 3)), k=4)
    assert keep.all()


def test_clone_clumps_fragment_raw_dbscan_but_not_the_merged_one():
    """A surface made of clumps of in-place clones (2DGS densification in a short schedule): on the raw
    centres the k-NN eps measures the clumps and the largest cluster is a small part of the surface;
    merged per voxel of the surfel size, the surface stays whole and the floaters still go."""
    rng = np.random.default_rng(1)
    sites = rng.normal(size=(1500, 3))
    sites /= np.linalg.norm(sites, axis=1, keepdims=True)  # spacing ~ sqrt(4π/1500) ≈ 0.09
    surface = np.repeat(sites, 5, axis=0) + rng.normal(scale=1e-4, size=(7500, 3))
    island = rng.normal(scale=0.02, size=(40, 3)) + np.array([3.0, 0, 0])
    stray = rng.uniform(-4, 4, size=(60, 3))
    stray = stray[np.linalg.norm(stray, axis=1) > 2.0]
    points = np.concatenate([surface, island, stray])
    raw, _ = dbscan_keep_mask(points, k=4, percentile=90.0)
    assert raw[:7500].mean() < 0.5
    merged, eps = dbscan_keep_mask(points, k=4, percentile=90.0, voxel=0.09)
    assert eps > 0.05
    assert merged[:7500].mean() > 0.97
    assert not merged[7500:].any()


def test_dbscan_applies_unless_masks_composite_a_random_background():
    assert dbscan_applies(True, False, random_background=False, has_masks=False)
    assert dbscan_applies(True, False, random_background=True, has_masks=False)  # random colour, nothing composited
    assert dbscan_applies(True, False, random_background=False, has_masks=True)
    assert not dbscan_applies(True, False, random_background=True, has_masks=True)
    assert dbscan_applies(True, True, random_background=True, has_masks=True)
    assert not dbscan_applies(False, True, random_background=False, has_masks=False)
