"""acesel_lab.diagnostics.head_recipes: the timed training the head diagnostics share."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from acesel_lab.diagnostics.head_recipes import train_timed
from acesel_ros.core import trainer
from test_head_training import toy_buffer
from tiny_config import tiny_preset


def test_train_timed_reports_its_columns_and_restores_the_trainers_head_constructor():
    buf, posed = toy_buffer(n=1000)
    cfg = tiny_preset(head_width=32, batch_size=256)
    product = trainer._new_head
    built = []

    def stand_in(data, centre, c):
        built.append(True)
        return product(data, centre, c)

    head, curve, fit = train_timed(buf, posed, np.array([0.0, 0.0, 3.0]), cfg, torch.device("cpu"), 0,
                                   iterations=25, new_head=stand_in)
    assert built == [True] and trainer._new_head is product
    assert list(fit) == ["iterations", "ms_per_it", "train_s", "batch_in10"]
    assert fit["iterations"] == 25 == curve[-1][0] + 1
    assert fit["batch_in10"] == round(float(np.mean([c[2] for c in curve[-10:]])), 3)

    def broken(data, centre, c):
        raise RuntimeError("no head")

    with pytest.raises(RuntimeError, match="no head"):
        train_timed(buf, posed, np.zeros(3), cfg, torch.device("cpu"), 0, iterations=5, new_head=broken)
    assert trainer._new_head is product  # restored after a failure too
