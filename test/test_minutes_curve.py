"""The minutes curve's method specs and scoring: metres for generated scenes, shares of the camera spread for
real captures (5 "cm" = 1 % of the spread, 10 = 2 %)."""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from acesel_lab.diagnostics import minutes_curve as mc


def _frame(x: float):
    pose = np.eye(4)
    pose[0, 3] = x
    return SimpleNamespace(name=f"f{x:g}", pose=pose, K=np.eye(3),
                           load_image=lambda: np.zeros((4, 4), np.uint8))


def test_score_reads_real_captures_in_shares_of_the_spread(monkeypatch):
    train = [_frame(-10.0), _frame(10.0)]  # spread 10 units
    test = [_frame(0.0), _frame(1.0), _frame(2.0)]
    offsets = iter([0.05, 0.15, 0.5] * 2)  # translation errors, in scene units

    class FakeLocalizer:
        device = "cpu"

        def __init__(self, *a, **k):
            pass

    def localize(self, image, K, _it=offsets, _frames=iter(test * 2)):
        f = next(_frames)
        pose = f.pose.copy()
        pose[1, 3] += next(_it)
        return SimpleNamespace(ok=True, pose=pose, inliers=100, time_ms=1.0, timings={})

    FakeLocalizer.localize = localize
    monkeypatch.setattr(mc, "Localizer", FakeLocalizer)
    monkeypatch.setattr(mc, "read_ace_folder", lambda scene, split, **k: train if split == "train" else test)
    real = mc.score(None, False, None)
    # 0.05 / 0.15 / 0.5 units of a 10-unit spread are 0.5 / 1.5 / 5 %: one within 1 %, two within 2 %
    assert (real["pct_5cm5deg"], real["pct_10cm5deg"]) == (33.3, 66.7)
    assert real["med_pct_spread"] == 1.5 and real["med_cm"] == 7.5
    metric = mc.score(None, True, None)  # the same errors in metres: 5, 15, 50 cm
    assert (metric["pct_5cm5deg"], metric["pct_10cm5deg"]) == (0.0, 33.3)
    assert metric["med_cm"] == 15.0


def test_score_applies_the_query_transform_to_the_query_images_as_read(monkeypatch):
    from acesel_ros.core.frames import Frame
    pose = np.eye(4)
    rgb = np.zeros((4, 6, 3), np.uint8)
    rgb[..., 1] = 100  # green: grey 59 (0.587 * 100, rounded)
    train = [Frame("a", np.eye(3), pose, lambda: rgb), Frame("b", np.eye(3), pose + 0, lambda: rgb)]
    train[1].pose[0, 3] = 1.0
    test = [Frame("q", np.eye(3), pose, lambda: rgb)]
    seen = []

    class FakeLocalizer:
        device = "cpu"

        def __init__(self, *a, **k):
            pass

        def localize(self, image, K):
            seen.append(image)
            return SimpleNamespace(ok=True, pose=pose, inliers=100, time_ms=1.0, timings={})

    monkeypatch.setattr(mc, "Localizer", FakeLocalizer)
    monkeypatch.setattr(mc, "read_ace_folder", lambda scene, split, **k: train if split == "train" else test)
    mc.score(None, False, None, transform=lambda img: 255 - img[..., 1])
    assert seen[0].shape == (4, 6) and int(seen[0][0, 0]) == 255 - 100  # it saw the colour image
    mc.score(None, False, None)
    assert seen[1].shape == (4, 6, 3) and int(seen[1][0, 0, 1]) == 100  # no transform: as read


def test_a_method_names_its_preset_settings_and_mapping_seed():
    from acesel_lab.diagnostics.minutes_curve import parse_method

    assert parse_method("tri_s1=budget,seed=1,memory_rows=2000") == ("tri_s1", "budget", {"memory_rows": 2000, "seed": 1})
    assert parse_method("ace=cpu_wide") == ("ace", "cpu_wide", {})
    assert parse_method("e=budget,sampling.random_share=0.2,sampling=edge,seed=2") == (
        "e", "budget", {"sampling": {"random_share": 0.2, "strategy": "edge"}, "seed": 2})
    with pytest.raises(Exception, match="heads"):
        parse_method("x=budget,heads=2")  # a flag of its own in acesel-map, not a --set field


def test_score_localizes_with_the_given_encoder(monkeypatch):
    seen = {}

    class FakeLocalizer:
        device = "cpu"

        def __init__(self, map_path, encoder_path=None, device="auto"):
            seen["encoder"] = encoder_path

        def localize(self, image, K):
            return SimpleNamespace(ok=True, pose=np.eye(4), inliers=100, time_ms=1.0, timings={})

    train = [_frame(-1.0), _frame(1.0)]
    monkeypatch.setattr(mc, "Localizer", FakeLocalizer)
    monkeypatch.setattr(mc, "read_ace_folder", lambda scene, split, **k: train if split == "train" else train[:1])
    mc.score(None, False, None, encoder="runs/enc_x.safetensors")
    assert seen["encoder"] == "runs/enc_x.safetensors"
    mc.score(None, False, None)
    assert seen["encoder"] is None
