"""core/memory_rows.py: which buffer rows the scene memory keeps."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from acesel_ros.core.buffer import Buffer, attention_rank
from acesel_ros.core.config import ATTENTION_SELECTIONS, MEMORY_SELECTIONS, preset
from acesel_ros.core.errors import ConfigError
from acesel_ros.core.memory_rows import round_robin, select_rows


def _buffer(n_dense=9000, n_sparse=1000, seed=0, attention=False):
    """Known points: a dense blob at the origin and a sparse spread 10 m away; features: the
    dense blob's rows near-copies of one vector, the sparse rows independent. With
    `attention`, the sparse rows rank high (0.9-1) and are the informative set, the dense low."""
    rng = np.random.default_rng(seed)
    gt = np.concatenate([rng.normal(0, 0.05, (n_dense, 3)), rng.uniform(9, 11, (n_sparse, 3))])
    base = rng.normal(size=64)
    feats = np.concatenate([base + 0.05 * rng.normal(size=(n_dense, 64)),
                            rng.normal(size=(n_sparse, 64))])
    frame = rng.integers(0, 10, n_dense + n_sparse)
    n = n_dense + n_sparse
    rank = np.concatenate([rng.uniform(0, 0.9, n_dense), rng.uniform(0.9, 1, n_sparse)])
    return Buffer(torch.from_numpy(feats.astype(np.float16)), torch.rand(n, 2), torch.from_numpy(frame),
                  torch.from_numpy(gt.astype(np.float32)), torch.ones(n, dtype=torch.bool),
                  torch.from_numpy(rank.astype(np.float32)) if attention else None,
                  torch.arange(n) >= n_dense if attention else None)


def test_round_robin_gives_each_group_its_turn():
    groups = np.array([0] * 100 + [1] * 5 + [2] * 50)
    take = round_robin(groups, 30, np.random.default_rng(0))
    assert len(np.unique(take)) == 30
    counts = np.bincount(groups[take], minlength=3)
    assert counts[1] == 5 and sorted(counts[[0, 2]]) == [12, 13]


def test_random_is_the_former_draw():
    buf = _buffer()
    got = select_rows("random", 500, buf, np.random.default_rng(3))
    want = np.sort(np.random.default_rng(3).choice(len(buf), 500, replace=False))
    np.testing.assert_array_equal(got, want)


# coverage: the sparse region's voxels get their turns; distinct: of its 2n random candidates
# (a tenth sparse) it keeps the sparse ones, all of them, before any near-copy
@pytest.mark.parametrize("selection,least", [("coverage", 0.5), ("distinct", 0.18)])
def test_coverage_and_distinctness_keep_the_sparse_rows_random_thins(selection, least):
    buf = _buffer()
    n = 1000
    rand = select_rows("random", n, buf, np.random.default_rng(1))
    got = select_rows(selection, n, buf, np.random.default_rng(1))
    assert len(got) == n == len(np.unique(got)) and np.all(np.diff(got) > 0)
    sparse = lambda rows: float(np.mean(rows >= 9000))  # noqa: E731
    assert sparse(rand) < 0.12 and sparse(got) > least, (sparse(rand), sparse(got))


def test_frames_share_the_rows_evenly_and_n_is_capped():
    buf = _buffer()
    got = select_rows("frames", 100, buf, np.random.default_rng(0))
    assert np.bincount(buf.frame.numpy()[got], minlength=10).tolist() == [10] * 10
    assert len(select_rows("coverage", 10**6, buf,
                           np.random.default_rng(0))) == len(buf)


def test_an_unknown_selection_is_refused_by_name():
    buf = _buffer(90, 10)
    with pytest.raises(ConfigError, match="memory_selection"):
        select_rows("best", 10, buf, np.random.default_rng(0))
    with pytest.raises(ConfigError, match="memory_selection.*choose from random, coverage"):
        preset("budget", memory_selection="best")
    assert preset("cpu").memory_selection == "random" == MEMORY_SELECTIONS[0]
    assert preset("budget").memory_selection == "frames"


@pytest.mark.parametrize("selection", ATTENTION_SELECTIONS)
def test_attention_selections_keep_the_informative_rows_first(selection):
    buf = _buffer(attention=True)
    got = select_rows(selection, 600, buf, np.random.default_rng(0))
    assert len(got) == 600 == len(np.unique(got)) and np.all(got >= 9000)  # all of them sparse
    got = select_rows(selection, 1500, buf, np.random.default_rng(0))  # the set, then the rest
    assert np.sum(got >= 9000) == 1000 and len(got) == 1500
    if selection == "attention":  # the rest by rank: the 500 highest dense rows
        dense = buf.attention.numpy()[got[got < 9000]]
        assert dense.min() >= np.sort(buf.attention.numpy()[:9000])[-500]
    with pytest.raises(ConfigError, match=f"memory_selection: {selection}: the buffer was filled without"):
        select_rows(selection, 10, _buffer(90, 10), np.random.default_rng(0))


def test_attention_rank_is_the_share_within_the_image():
    scores = np.array([[0.5, 0.1], [0.9, 0.3]], np.float32)
    valid = np.array([[True, True], [True, False]])
    np.testing.assert_allclose(attention_rank(scores, valid), [[2 / 3, 1 / 3], [1.0, 0.0]])
