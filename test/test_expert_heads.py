"""acesel_lab.diagnostics.expert_heads: each row goes through the expert of its nearest centre,
in its own place, and raw rows route as their whitened selves do (so folding the whitening
into the input layer changes nothing)."""
from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from acesel_lab.diagnostics.expert_heads import ExpertHead
from acesel_ros.core.clustering import kmeans
from acesel_ros.core.whitening import fit_whitening, fold_into_linear


def test_rows_go_to_their_nearest_centres_expert_in_place_and_raw_routes_as_whitened():
    g = torch.Generator().manual_seed(0)
    torch.manual_seed(0)
    feats = torch.rand(2000, 32, generator=g)
    white = fit_whitening(feats.half(), 8, np.random.default_rng(0))
    z = white.apply(feats)
    centres = torch.from_numpy(kmeans(z.numpy(), 3, np.random.default_rng(0))[0]).float()
    head = ExpertHead(16, 1, (1.0, 2.0, 3.0), centres, white.mean, white.proj).eval()
    with torch.no_grad():
        out = head(z)
        expert = torch.cdist(z, centres).argmin(1)
        assert len(set(expert.tolist())) == 3
        h = F.relu(head.inp(z))
        for e in range(3):
            idx = (expert == e).nonzero().squeeze(1)
            torch.testing.assert_close(out[idx], head.experts[e](h[idx]))
        # another expert's answer differs: the routing matters
        assert not torch.allclose(out[:1], head.experts[(int(expert[0]) + 1) % 3](h[:1]))
        assert torch.equal(head.route(feats), expert)
        head.inp = fold_into_linear(head.inp, white, 32)
        torch.testing.assert_close(head(feats), out, atol=1e-4, rtol=1e-4)
