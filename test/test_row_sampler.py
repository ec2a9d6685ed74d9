"""The head's row sampler: uniform passes, and loss-proportional draws after the first pass."""
from __future__ import annotations

import pytest
import torch

from acesel_ros.core.config import preset
from acesel_ros.core.errors import ConfigError
from acesel_ros.core.row_sampler import CHUNK, RowSampler


def test_uniform_passes_read_every_row_once_per_pass():
    torch.manual_seed(3)
    s = RowSampler(1000, 100, 0.0, torch.device("cpu"))
    for _ in range(3):
        seen = torch.cat([s.next() for _ in range(10)])
        assert sorted(seen.tolist()) == list(range(1000))
    s.update(torch.arange(100), torch.ones(100))  # uniform: nothing recorded
    assert s.loss is None


def test_uniform_passes_are_the_seeded_permutations():
    """Focus 0 draws exactly what the training loop drew before the sampler existed."""
    torch.manual_seed(5)
    want = torch.randperm(50)
    torch.manual_seed(5)
    s = RowSampler(50, 20, 0.0, torch.device("cpu"))
    assert torch.equal(torch.cat([s.next(), s.next()]), want[:40])


def test_first_pass_is_uniform_then_rows_are_drawn_by_loss():
    torch.manual_seed(0)
    n, bs = 1000, 100
    s = RowSampler(n, bs, 1.0, torch.device("cpu"))
    first = []
    for _ in range(n // bs):
        b = s.next()
        first.append(b)
        s.update(b, (b < 100).float() * 4.0 + (b >= 900).float())  # rows 0-99: loss 4, 900-999: 1
    assert sorted(torch.cat(first).tolist()) == list(range(n))
    drawn = torch.cat([s.next() for _ in range(4 * CHUNK)])
    hard, mid = (drawn < 100).float().mean().item(), (drawn >= 900).float().mean().item()
    # weights 4 : 1 : ~0 (the floor): about 0.8 / 0.2 of the draws, next to none from the rest
    assert hard == pytest.approx(0.8, abs=0.03)
    assert mid == pytest.approx(0.2, abs=0.03)
    assert 1.0 - hard - mid < 0.01


def test_square_root_focus_flattens_the_weights():
    torch.manual_seed(1)
    s = RowSampler(200, 100, 0.5, torch.device("cpu"))
    for _ in range(2):
        b = s.next()
        s.update(b, torch.where(b < 100, 9.0, 1.0))
    drawn = torch.cat([s.next() for _ in range(2 * CHUNK)])
    assert (drawn < 100).float().mean().item() == pytest.approx(0.75, abs=0.03)  # 3 : 1


def test_negative_focus_is_refused_by_name():
    with pytest.raises(ConfigError, match="hard_focus"):
        preset("cpu", hard_focus=-1.0)
