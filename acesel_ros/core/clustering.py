"""k-means: k-means++ seeding, then Lloyd's iterations, on N x d rows.

Used for the frames of a multi-head map (camera positions, d = 3) and in the lab for feature
rows (tens of thousands x 128). Memory and time are O(N k) per iteration: distances come from
one matrix product, never an N x k x d array.
"""
from __future__ import annotations

import numpy as np


def _sq_dists(x: np.ndarray, sq: np.ndarray, centres: np.ndarray) -> np.ndarray:
    """N x k squared distances ||x - c||^2 = ||x||^2 - 2 x.c + ||c||^2 (clipped at 0)."""
    return np.maximum(sq[:, None] - 2.0 * (x @ centres.T) + (centres * centres).sum(1)[None], 0.0)


def kmeans(points: np.ndarray, k: int, rng: np.random.Generator, iters: int = 50) -> tuple[np.ndarray, np.ndarray]:
    """(centres k x d, labels N) of `points` (N x d). Seeding draws the first centre uniformly
    and each next one with probability proportional to the squared distance to the nearest
    centre so far; Lloyd's iterations stop when the centres no longer move. A centre left
    without rows keeps its place."""
    x = np.asarray(points, dtype=np.float64)
    n = len(x)
    centres = [x[rng.integers(n)]]
    d = ((x - centres[0]) ** 2).sum(1)
    for _ in range(1, k):
        centres.append(x[rng.choice(n, p=d / d.sum())] if d.sum() > 0 else x[0])
        d = np.minimum(d, ((x - centres[-1]) ** 2).sum(1))
    centres = np.array(centres)
    sq = (x * x).sum(1)
    labels = np.argmin(_sq_dists(x, sq, centres), 1)
    for _ in range(iters):
        counts = np.bincount(labels, minlength=k)
        sums = np.zeros_like(centres)
        np.add.at(sums, labels, x)
        new = np.where(counts[:, None] > 0, sums / np.maximum(counts, 1)[:, None], centres)
        if np.allclose(new, centres):
            break
        centres = new
        labels = np.argmin(_sq_dists(x, sq, centres), 1)
    return centres, labels
