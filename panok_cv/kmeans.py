"""K-Means segmentation of the control points (paper eqs. 6-7; docs/method.md step 6).

Euclidean: scikit-learn's k-means; SSE = sum of squared distances (its inertia).
Correlation (eq. 6, MATLAB's 'correlation'): k-means on the row-centred, unit-normalised vectors; the
SSE reported is eq. 6 computed directly, sum over points of d(x, c)^2 with d(x, c) = 1 - corr(x, c).
Each of ``replicates`` runs starts from its own seeded k-means++ initialisation; the lowest SSE is kept.
"""
from dataclasses import dataclass

import numpy as np
from sklearn.cluster import KMeans
from sklearn.metrics import silhouette_score

from .errors import InputError

DISTANCES = ("euclidean", "correlation")


@dataclass(frozen=True)
class Segmentation:
    """labels (N,), centres (k, p) in the input space, sse of the kept run, sse of every replicate."""
    labels: np.ndarray
    centres: np.ndarray
    sse: float
    replicate_sse: tuple
    n_iter: int
    distance: str


def _standardise_rows(x):
    c = x - x.mean(axis=1, keepdims=True)
    n = np.linalg.norm(c, axis=1, keepdims=True)
    return c / np.where(n > 0, n, 1.0)


def correlation_distance(x, c):
    """Eq. 6: d(x, c) = 1 - (x - xbar)(c - cbar)' / (|x - xbar| |c - cbar|), rows of x against c (p,)."""
    xc = x - x.mean(axis=-1, keepdims=True)
    cc = c - c.mean(axis=-1, keepdims=True)
    return 1.0 - np.sum(xc * cc, axis=-1) / (np.linalg.norm(xc, axis=-1) * np.linalg.norm(cc, axis=-1))


def segmentation_sse(x, labels, centres, distance):
    """SSE of eq. 6 for a labelling: Euclidean squared distances, or squared correlation distances."""
    if distance == "euclidean":
        return float(np.sum((x - centres[labels]) ** 2))
    return float(np.sum(correlation_distance(x, centres[labels]) ** 2))


def kmeans_segmentation(x, k, distance="euclidean", replicates=10, max_iter=1000, seed=0):
    """Cluster (N, p) points into k groups; keep the replicate with the lowest SSE."""
    x = np.asarray(x, dtype=np.float64)
    if distance not in DISTANCES:
        raise InputError(f"distance: expected one of {DISTANCES}, got {distance!r}")
    if not isinstance(k, (int, np.integer)) or k < 1:
        raise InputError(f"clusters: expected a positive integer, got {k!r}")
    if k > len(x):
        raise InputError(f"clusters: {k} clusters need at least {k} control points, got {len(x)}")
    data = x if distance == "euclidean" else _standardise_rows(x)
    best = None
    sses = []
    for r in range(replicates):
        km = KMeans(n_clusters=k, n_init=1, max_iter=max_iter, random_state=seed + r, tol=0.0).fit(data)
        labels = km.labels_
        if distance == "euclidean":
            centres = km.cluster_centers_
        else:
            centres = np.array([data[labels == j].mean(axis=0) for j in range(k)])
        sse = segmentation_sse(data, labels, centres, distance)
        sses.append(sse)
        if best is None or sse < best[0]:
            best = (sse, labels, centres, km.n_iter_)
    return Segmentation(best[1], best[2], best[0], tuple(sses), int(best[3]), distance)


def choose_k(x, candidates=None, seed=0, distance="euclidean"):
    """Data-driven k: the candidate with the highest silhouette (on at most 2000 points: linear cost)."""
    x = np.asarray(x, dtype=np.float64)
    n = len(x)
    if candidates is None:
        candidates = range(4, max(5, min(20, n // 4) + 1))
    scores = {}
    data = x if distance == "euclidean" else _standardise_rows(x)
    for k in candidates:
        if k >= n:
            continue
        seg = kmeans_segmentation(x, k, distance, replicates=3, seed=seed)
        if len(np.unique(seg.labels)) < 2:
            continue
        scores[k] = float(silhouette_score(data, seg.labels, sample_size=min(n, 2000), random_state=seed))
    if not scores:
        raise InputError(f"clusters auto: too few control points ({n}) to choose a number of clusters")
    return max(scores, key=scores.get), scores
