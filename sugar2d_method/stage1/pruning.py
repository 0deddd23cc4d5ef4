"""DBSCAN pruning of floating surfels (2D-SuGaR supplementary §2).

k-NN distances of the surfel centres (k = 4), eps = their 90th percentile, `DBSCAN(eps,
min_samples=k)`; the largest cluster is kept, everything else (smaller clusters and noise) removed.

Clone clumps: 2DGS densification clones a surfel in place, and in a short schedule clones have few
steps to drift apart, so the centres form tight clumps of near-copies. The k-NN distances then
measure the clumps, not the spacing of the surface, and DBSCAN splits one surface into hundreds of
clusters (on a 1000-step bunny run: 96% of the surfels outside the largest one). With `voxel` > 0
the centres are first merged per voxel of that size (their mean), DBSCAN runs on the merged points
with the same k-NN rule, and each surfel takes its voxel's label. The model passes the median surfel
size (a property of the model, not of the scene).

Masked scenes: where the scene masks composite the training target over a random background (the
"auto" background on a masked scene), a surfel in empty space covers pixels whose colour changes
every step, so the photometric loss already removes floaters. DBSCAN's "largest cluster" rule then
mostly removes real surface that few views see, which gaps wider than eps cut off from the main
cloud (two synthetic scenes, `benchmarks/RESULTS.md`, Stage 1, 2026-12-12). `dbscan_applies` therefore
skips it there unless `dbscan_with_masks` asks for it; unmasked captures keep the paper's pruning.
"""

from __future__ import annotations

import numpy as np
import torch
from sklearn.cluster import DBSCAN
from sklearn.neighbors import NearestNeighbors


def _largest_cluster(points: np.ndarray, k: int, percentile: float) -> tuple[np.ndarray, float]:
    if len(points) <= k:
        return np.ones(len(points), dtype=bool), 0.0
    dist, _ = NearestNeighbors(n_neighbors=k + 1).fit(points).kneighbors(points)  # column 0 is the point itself
    eps = float(np.percentile(dist[:, k], percentile))
    if eps <= 0:
        return np.ones(len(points), dtype=bool), eps
    labels = DBSCAN(eps=eps, min_samples=k).fit(points).labels_
    clustered = labels[labels >= 0]
    if len(clustered) == 0:
        return np.ones(len(points), dtype=bool), eps
    return labels == np.bincount(clustered).argmax(), eps


def dbscan_applies(enabled: bool, with_masks: bool, random_background: bool, has_masks: bool) -> bool:
    """Whether the DBSCAN prune runs: when `enabled`, unless masks composite a random background
    (see the module note) and `with_masks` is off."""
    return enabled and (with_masks or not (random_background and has_masks))


def clone_merge_voxel(log_scales: torch.Tensor) -> float:
    """The merge voxel: the median over surfels of the larger scale (scales stored as logs)."""
    return float(torch.exp(log_scales).max(dim=1).values.median())


def dbscan_keep_mask(points: np.ndarray, k: int = 4, percentile: float = 90.0, voxel: float = 0.0) -> tuple[np.ndarray, float]:
    """Boolean mask of the points in the largest DBSCAN cluster, and the eps used; `voxel` > 0 merges
    the points per voxel first (see the module note)."""
    points = np.asarray(points, dtype=np.float64)
    if voxel <= 0:
        return _largest_cluster(points, k, percentile)
    _, cell = np.unique(np.floor(points / voxel).astype(np.int64), axis=0, return_inverse=True)
    cell = cell.reshape(-1)
    counts = np.bincount(cell)
    merged = np.zeros((len(counts), 3))
    np.add.at(merged, cell, points)
    keep, eps = _largest_cluster(merged / counts[:, None], k, percentile)
    return keep[cell], eps
