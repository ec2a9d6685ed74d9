"""core.clustering.kmeans: separated clusters found, empty clusters kept, many rows handled."""
from __future__ import annotations

import time

import numpy as np

from acesel_ros.core.clustering import kmeans


def test_kmeans_separates_two_clusters():
    rng = np.random.default_rng(0)
    pts = np.vstack([rng.normal(0, 0.1, (20, 3)), rng.normal(10, 0.1, (30, 3))])
    centres, labels = kmeans(pts, 2, rng)
    assert sorted(np.bincount(labels).tolist()) == [20, 30]
    assert np.allclose(sorted(centres[:, 0]), [0, 10], atol=0.2)
    # every label is its row's nearest centre
    d = ((pts[:, None] - centres[None]) ** 2).sum(-1)
    assert np.array_equal(labels, d.argmin(1))


def test_kmeans_finds_separated_clusters_in_many_wide_rows():
    """60 000 x 128 rows in 8 clusters (the lab's feature rows): every true centre is found.
    (An N x k x d broadcast would hold 61 M values per iteration; this takes about a second.)"""
    rng = np.random.default_rng(1)
    true = rng.normal(0, 10, (8, 128))
    rows = true[np.arange(60_000) % 8] + rng.normal(0, 0.5, (60_000, 128))
    t = time.perf_counter()
    centres, labels = kmeans(rows, 8, np.random.default_rng(3), iters=25)
    elapsed = time.perf_counter() - t
    dist = np.sqrt(((true[:, None] - centres[None]) ** 2).sum(-1))
    assert dist.min(1).max() < 0.1  # each true centre has a found one within 0.1
    assert len(np.unique(labels)) == 8
    print(f"kmeans 60000 x 128, k=8: {elapsed:.2f} s")


def test_kmeans_with_more_centres_than_distinct_points_keeps_them_all():
    pts = np.array([[0.0, 0.0]] * 5 + [[1.0, 1.0]] * 5)
    centres, labels = kmeans(pts, 3, np.random.default_rng(0))
    assert centres.shape == (3, 2) and np.isfinite(centres).all()
    assert set(labels.tolist()) <= {0, 1, 2} and len(set(labels[:5].tolist())) == 1
