"""The head's optimisers: Newton-Schulz orthogonalisation, the AdamW half of MuonAdamW against
torch's AdamW, and a Muon-trained head that fits."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from acesel_ros.core.errors import ConfigError
from acesel_ros.core.optim import MuonAdamW, head_optimizer, orthogonalize
from acesel_ros.core.trainer import train_head
from test_head_training import toy_buffer
from tiny_config import tiny_preset


@pytest.mark.parametrize("shape", [(64, 64), (96, 32), (32, 96)])
def test_orthogonalize_is_close_to_the_polar_factor(shape):
    gen = torch.Generator().manual_seed(0)
    u, _, vt = torch.linalg.svd(torch.randn(*shape, generator=gen), full_matrices=False)
    g = u @ torch.diag(torch.logspace(-1, 0, min(shape))) @ vt * 7.0  # a 10x spread of gains
    o = orthogonalize(g)
    assert o.shape == g.shape
    sv = torch.linalg.svdvals(o)
    # the quintic maps every singular value into roughly [0.68, 1.13], none near 0
    assert 0.6 < float(sv.min()) and float(sv.max()) < 1.2, sv
    cos = float((o * (u @ vt)).sum() / (o.norm() * (u @ vt).norm()))
    assert cos > 0.97, cos


def test_the_adamw_groups_match_torch_adamw():
    torch.manual_seed(0)
    a, b = torch.nn.Linear(8, 3), torch.nn.Linear(8, 3)
    b.load_state_dict(a.state_dict())
    ref = torch.optim.AdamW(a.parameters(), lr=1e-2)
    ours = MuonAdamW([{"params": list(b.parameters())}], lr=1e-2)
    x = torch.randn(64, 8)
    for _ in range(20):
        for m, opt in ((a, ref), (b, ours)):
            opt.zero_grad()
            (m(x) ** 2).mean().backward()
            opt.step()
    for p, q in zip(a.parameters(), b.parameters()):
        torch.testing.assert_close(p, q, rtol=1e-5, atol=1e-6)


def test_muon_takes_the_weight_matrices_and_adamw_the_rest():
    from acesel_ros.core.head import RegressionHead

    head = RegressionHead(in_channels=32, width=64, blocks=1)
    opt = head_optimizer(head, "muon", 1e-3)
    muon = {id(p) for g in opt.param_groups if g["muon"] for p in g["params"]}
    named = dict(head.named_parameters())
    assert {n for n, p in named.items() if id(p) in muon} == {
        "inp.weight", "blocks.0.l1.weight", "blocks.0.l2.weight", "blocks.0.l3.weight",
        "fc1.weight", "fc2.weight"}
    with pytest.raises(ValueError, match="optimizer"):
        head_optimizer(head, "sgd", 1e-3)
    with pytest.raises(ConfigError, match="optimizer"):
        tiny_preset(optimizer="sgd")


def test_a_muon_trained_head_fits_the_toy_buffer():
    """The toy of test_head_training: 300 iterations on whitened features fit the points to a
    few centimetres (an untrained head is ~1 m off, a Muon step of the wrong sign diverges)."""
    buf, posed = toy_buffer()
    cfg = tiny_preset(head_width=64, batch_size=512, whiten_dims=16, optimizer="muon")
    head, _ = train_head(buf, posed, np.array([0.0, 0.0, 3.0]), cfg, torch.device("cpu"),
                         np.random.default_rng(0), progress=False, iterations=300)
    with torch.no_grad():
        err = (head(buf.feats.float()) - buf.gt).norm(dim=1)
    assert float(err.median()) < 0.06, float(err.median())
