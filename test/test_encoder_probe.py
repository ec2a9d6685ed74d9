"""acesel_lab.diagnostics.encoder_probe --scene-wide: a query cell's best match among all
mapping cells, right when its surface point is within the radius. Checked on queries placed
exactly at mapping poses (every cell finds itself) and with features that carry no information."""
from __future__ import annotations

from dataclasses import replace

import torch

from acesel_lab.diagnostics import encoder_probe as probe
from acesel_lab.scenes.families import build_family
from acesel_ros.core.encoder import FastEncoder
from scene_fixtures import identical_views_scene


class _Noise(torch.nn.Module):
    def forward(self, x):
        return torch.randn(x.shape[0], 512, x.shape[2] // 8, x.shape[3] // 8)


def test_scene_wide_probe_finds_identical_views_and_rejects_noise():
    torch.manual_seed(0)
    same = identical_views_scene()
    with torch.no_grad():
        enc = FastEncoder().eval()
        pct, n = probe.scene_probe(enc, same, probe.mapping_cells(enc, same, {}, 1), n_points=200)
        assert n > 300 and pct > 99.0  # the query cell itself is in the bank, at similarity 1
        noise, _ = probe.scene_probe(_Noise(), same, probe.mapping_cells(_Noise(), same, {}, 1), n_points=200)
    assert noise < 10.0


def test_scene_wide_probe_leaves_out_unmapped_cells():
    """Occluders were never mapped: their cells are not counted, so with identical views and
    occluders the probe still finds every counted cell."""
    torch.manual_seed(0)
    scene = build_family("lighting_occluders", seed=3, n_train=4, n_test=3, height=96)
    occluded = replace(scene, train=scene.test, test_lights=None)  # mapped from the query poses
    with torch.no_grad():
        enc = FastEncoder().eval()
        bank = probe.mapping_cells(enc, occluded, {}, 1)
        pct, n = probe.scene_probe(enc, occluded, bank, n_points=200)
        _, n_all = probe.scene_probe(enc, replace(occluded, test_occluders=None), bank, n_points=200)
    # counted, the occluder cells (about a third of these views) would pull it to about 65 %;
    # cells next to an occluder still see it in their receptive field, hence not 100 %
    assert pct > 85.0 and n < 0.85 * n_all
