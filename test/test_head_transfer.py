"""acesel_lab.diagnostics.head_transfer: a source head's weights carried into another scene's
whitened space, and the head constructor that starts from them."""
from __future__ import annotations

import numpy as np
import torch
from types import SimpleNamespace

from acesel_lab.diagnostics.head_transfer import carry_input_layer, started_from
from acesel_ros.core.head import RegressionHead
from acesel_ros.core.whitening import fit_whitening


def _features(n=5000, c=16, seed=0):
    g = torch.Generator().manual_seed(seed)
    return ((torch.randn(n, c, generator=g) @ torch.randn(c, c, generator=g)).relu() + 0.1).half()


def test_carried_layer_on_whitened_features_equals_the_raw_layer():
    f = _features()
    white = fit_whitening(f, 16, np.random.default_rng(0))  # all directions kept: exact
    layer = torch.nn.Linear(16, 8)
    carried = carry_input_layer(layer, white)
    assert carried.in_features == 16 and carried.out_features == 8
    with torch.no_grad():
        np.testing.assert_allclose(carried(white.apply(f)).numpy(), layer(f.float()).numpy(), atol=1e-3)
    # with fewer kept directions it is the raw layer on the features' projection onto them
    part = fit_whitening(f, 6, np.random.default_rng(0))
    with torch.no_grad():
        z = part.apply(f)
        back = part.mean + z @ torch.linalg.pinv(part.proj.double()).float().T
        np.testing.assert_allclose(carry_input_layer(layer, part)(z).numpy(), layer(back).numpy(), atol=1e-3)


def test_started_head_keeps_the_source_weights_but_its_own_centre():
    torch.manual_seed(0)
    source = RegressionHead(in_channels=16, width=32, blocks=1, centre=(5.0, 5.0, 5.0))
    f = _features()
    data = SimpleNamespace(white=fit_whitening(f, 8, np.random.default_rng(0)), channels=16, feats=f)
    cfg = SimpleNamespace(head_width=32, head_blocks=1)
    head = started_from(source, reset_output=False)(data, np.zeros(3), cfg)
    assert torch.equal(head.centre, torch.zeros(3)) and head.inp.in_features == 8
    for name in ("fc1.weight", "fc3.weight", "blocks.0.l2.bias"):
        assert torch.equal(head.state_dict()[name], source.state_dict()[name])
    reset = started_from(source, reset_output=True)(data, np.zeros(3), cfg)
    assert torch.equal(reset.state_dict()["fc2.weight"], source.state_dict()["fc2.weight"])
    assert not torch.equal(reset.state_dict()["fc3.weight"], source.state_dict()["fc3.weight"])
