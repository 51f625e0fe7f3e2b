"""Cluster centres of the MSD population (method.md §4): k-means++ then warm-started Lloyd."""

from __future__ import annotations

import numpy as np

from cosim.core.jit import jit
from cosim.swarm.nearest import NearestTracker


@jit
def cluster_means(y: np.ndarray, label: np.ndarray, centers: np.ndarray) -> np.ndarray:
    """Mean of each label's points (a Lloyd update); a centre with no points stays."""
    k = centers.shape[0]
    count = np.zeros(k)
    sx = np.zeros(k)
    sy = np.zeros(k)
    for r in range(y.shape[0]):
        c = label[r]
        count[c] += 1.0
        sx[c] += y[r, 0]
        sy[c] += y[r, 1]
    out = centers.copy()
    for c in range(k):
        if count[c] > 0:
            out[c, 0] = sx[c] / count[c]
            out[c, 1] = sy[c] / count[c]
    return out


def kmeans_pp(y: np.ndarray, k: int, rng: np.random.Generator) -> np.ndarray:
    """k-means++ seeding: each new centre drawn with probability ∝ squared distance."""
    centers = np.empty((k, 2))
    centers[0] = y[rng.integers(len(y))]
    d2 = ((y - centers[0]) ** 2).sum(axis=1)
    for c in range(1, k):
        total = d2.sum()
        idx = rng.choice(len(y), p=d2 / total) if total > 0 else rng.integers(len(y))
        centers[c] = y[idx]
        d2 = np.minimum(d2, ((y - centers[c]) ** 2).sum(axis=1))
    return centers


def nearest_label(y: np.ndarray, centers: np.ndarray) -> np.ndarray:
    """Index of the nearest centre of each point (squared distances; ties: lowest index)."""
    dx = y[:, 0, None] - centers[None, :, 0]
    dy = y[:, 1, None] - centers[None, :, 1]
    return np.argmin(dx * dx + dy * dy, axis=1)


def kmeans(y: np.ndarray, k: int, rng: np.random.Generator, max_iters: int = 300) -> np.ndarray:
    """k-means++ seeds refined by Lloyd until the assignment stops changing."""
    centers = kmeans_pp(y, k, rng)
    label = None
    for _ in range(max_iters):
        new_label = nearest_label(y, centers)
        if label is not None and np.array_equal(new_label, label):
            break
        label = new_label
        centers = cluster_means(y, label, centers)  # one Lloyd update
    return centers


class LloydTracker:
    """Warm-started Lloyd iterations, step after step, for slowly moving points.

    Each point's nearest centre is kept by a `NearestTracker` (no radius), so a step
    re-labels only the points whose safety margin the motion used up; labels and
    centres equal plain Lloyd iterations on the same inputs exactly (a test checks it
    against `tests/reference/law.py`'s numpy `lloyd`).
    """

    def __init__(self) -> None:
        self.labels = NearestTracker(np.inf)

    def step(self, y: np.ndarray, centers: np.ndarray, iters: int = 1) -> np.ndarray:
        """`iters` Lloyd iterations from `centers`; an empty cluster keeps its centre."""
        y = np.ascontiguousarray(y, dtype=np.float64)
        centers = np.ascontiguousarray(centers, dtype=np.float64)
        for _ in range(iters):
            centers = cluster_means(y, self.labels.update(y, centers), centers)
        return centers
