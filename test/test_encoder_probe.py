"""scripts/encoder_probe.py --scene-wide: a query cell's best match among all mapping cells,
right when its surface point is within the radius. Checked on queries placed exactly at
mapping poses (every cell finds itself) and with features that carry no information."""
from __future__ import annotations

import importlib.util
from dataclasses import replace
from pathlib import Path

import torch

from acesel_ros.core.encoder import FastEncoder
from acesel_ros.data.scenes import build_family

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "encoder_probe.py"


def _probe_module():
    spec = importlib.util.spec_from_file_location("encoder_probe", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


class _Noise(torch.nn.Module):
    def forward(self, x):
        return torch.randn(x.shape[0], 512, x.shape[2] // 8, x.shape[3] // 8)


def test_scene_wide_probe_finds_identical_views_and_rejects_noise():
    probe = _probe_module()
    torch.manual_seed(0)
    scene = build_family("lighting_occluders", seed=3, n_train=4, n_test=3, height=96)
    same = replace(scene, test=scene.train[:3], test_lights=None, test_occluders=None)
    with torch.no_grad():
        pct, n = probe.scene_probe(FastEncoder().eval(), same, {}, stride=1, n_points=200)
        assert n > 300 and pct > 99.0  # the query cell itself is in the bank, at similarity 1
        noise, _ = probe.scene_probe(_Noise(), same, {}, stride=1, n_points=200)
    assert noise < 10.0
    # every 2nd mapping frame only: frames 1 and 3 are no longer in the bank
    with torch.no_grad():
        half, _ = probe.scene_probe(FastEncoder().eval(), same, {}, stride=2, n_points=200)
    assert 55.0 < half < 80.0  # queries 0 and 2 find themselves, query 1 (mostly) not
