"""acesel_lab.diagnostics.head_vs_lookup: the head and the lookup scored on the same query
cells, split into edge and other cells. Checked with an oracle head (the cells' true points), a
head that says the origin for every cell, and queries placed exactly at mapping poses."""
from __future__ import annotations

import torch

from acesel_lab.diagnostics import head_vs_lookup as hv
from acesel_ros.core.encoder import FastEncoder
from scene_fixtures import identical_views_scene


class _ListHead:
    """Answers the i-th predict_map call with the i-th of the given H x W x 3 point maps."""

    def __init__(self, maps):
        self.maps = list(maps)

    def predict_map(self, feats):
        return self.maps.pop(0)


def test_head_and_lookup_scores_the_same_cells():
    torch.manual_seed(0)
    same = identical_views_scene()
    with torch.no_grad():
        enc = FastEncoder().eval()
        bank = hv.probe.mapping_cells(enc, same, {}, 1)
        truth = []
        for i, T in enumerate(same.test):
            img, depth = hv.probe.render_query(same, i)
            f, xyz, ok = hv.probe.cell_points(enc, img, depth, same.K, T)
            truth.append(xyz.clone())  # N x 3, the order predict_map(...).reshape(-1, 3) has
        oracle = hv.head_and_lookup(enc, _ListHead(truth), same, bank, n_points=200)
        origin = hv.head_and_lookup(enc, _ListHead([torch.zeros_like(t) for t in truth]), same, bank,
                                    n_points=200)
    n, head_right, lookup_right = oracle["all"]
    assert n > 300 and head_right == n            # the true points are right, every one
    assert lookup_right > 0.99 * n                # each query cell is itself in the bank
    assert origin["all"][0] == n and origin["all"][1] == 0 and origin["all"][2] == lookup_right
    edge, other = oracle["edge"], oracle["other"]
    assert edge[0] > 0 and other[0] > 0 and edge[0] + other[0] == n
    assert edge[1] + other[1] == head_right and edge[2] + other[2] == lookup_right
