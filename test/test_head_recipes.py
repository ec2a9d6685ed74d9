"""acesel_lab.diagnostics.head_recipes: the timed training the head diagnostics share."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from acesel_lab.diagnostics.head_recipes import train_timed
from acesel_ros.core import trainer
from test_head_training import toy_buffer
from tiny_config import tiny_preset


def test_train_timed_reports_its_columns_and_trains_the_head_its_constructor_makes():
    buf, posed = toy_buffer(n=1000)
    cfg = tiny_preset(head_width=32, batch_size=256)
    built = []

    def stand_in(data, centre, c):
        head = trainer.new_head(data, centre, c)
        built.append(head)
        return head

    head, curve, fit = train_timed(buf, posed, np.array([0.0, 0.0, 3.0]), cfg, torch.device("cpu"), 0,
                                   iterations=25, new_head=stand_in)
    assert len(built) == 1 and head is built[0]  # the stand-in's head is the one trained and returned
    assert list(fit) == ["iterations", "ms_per_it", "train_s", "batch_in10"]
    assert fit["iterations"] == 25 == curve[-1][0] + 1
    assert fit["batch_in10"] == round(float(np.mean([c[2] for c in curve[-10:]])), 3)
    # without one, the product's constructor makes it: same seed, same start, same weights
    plain, _, _ = train_timed(buf, posed, np.array([0.0, 0.0, 3.0]), cfg, torch.device("cpu"), 0, iterations=25)
    assert all(torch.equal(a, b) for a, b in zip(plain.state_dict().values(), head.state_dict().values()))
    assert plain.inp.out_features == 32

    def broken(data, centre, c):
        raise RuntimeError("no head")

    with pytest.raises(RuntimeError, match="no head"):
        train_timed(buf, posed, np.zeros(3), cfg, torch.device("cpu"), 0, iterations=5, new_head=broken)
