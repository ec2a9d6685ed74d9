"""acesel_lab.diagnostics.effect_invariance: a cell is kept when its nearest clean cell is within
one cell of it, and edge cells are the 8 x 8 blocks holding a Canny edge."""
from __future__ import annotations

import numpy as np
import torch

from acesel_lab.diagnostics.effect_invariance import edge_cells, kept_cells


def test_identical_features_keep_every_cell_and_shifted_ones_lose_them():
    g = torch.Generator().manual_seed(0)
    f = torch.rand(16, 6, 9, generator=g)
    assert bool(kept_cells(f, f).all())
    shifted = torch.roll(f, 3, dims=2)  # every cell 3 cells away from its own content
    k = kept_cells(f, shifted).reshape(6, 9)
    assert not bool(k.any())
    one = torch.roll(f, 1, dims=2)  # one cell away: still within the tolerance, except at the wrap
    assert kept_cells(f, one).reshape(6, 9)[:, 1:].all()


def test_edge_cells_are_the_blocks_with_an_edge():
    grey = np.zeros((48, 72), np.uint8)
    grey[:, 36:] = 200  # a vertical step between cell columns 3 and 4 (x = 36 = 4.5 cells)
    e = edge_cells(grey, 6, 9)
    assert e[:, 4].all()
    assert not e[:, :3].any() and not e[:, 6:].any()
