"""DBSCAN pruning of floating surfels (2D-SuGaR supplementary §2).

k-NN distances of the surfel centres (k = 4), eps = their 90th percentile, `DBSCAN(eps,
min_samples=k)`; the largest cluster is kept, everything else (smaller clusters and noise) removed.
"""

from __future__ import annotations

import numpy as np
from sklearn.cluster import DBSCAN
from sklearn.neighbors import NearestNeighbors


def dbscan_keep_mask(points: np.ndarray, k: int = 4, percentile: float = 90.0) -> tuple[np.ndarray, float]:
    """Boolean mask of the points in the largest DBSCAN cluster, and the eps used."""
    points = np.asarray(points, dtype=np.float64)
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
    largest = np.bincount(clustered).argmax()
    return labels == largest, eps
