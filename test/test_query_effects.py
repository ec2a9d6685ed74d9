"""acesel_lab.diagnostics.query_effects: one row per effect, each scoring the map with its own
transform of the query images ('none' leaves them as they are, every other one changes them)."""
from __future__ import annotations

import numpy as np

from acesel_lab.diagnostics import query_effects as qe
from acesel_ros.core.frames import to_grey


def test_one_scored_row_per_effect_each_with_its_transform(monkeypatch, capsys):
    rng = np.random.default_rng(0)
    img = rng.integers(0, 256, (120, 160, 3)).astype(np.uint8)  # a colour query, as read
    seen = []

    def fake_score(scene, metric, map_path, device, transform=None, encoder=None):
        seen.append(transform(img))
        return {"pct_5cm5deg": 50.0, "pct_10cm5deg": 75.0, "med_pct_spread": 1.25, "med_cm": 6.0,
                "med_deg": 0.5}

    monkeypatch.setattr(qe, "score", fake_score)
    assert qe.main(["--map", "m.acesel", "--scene", "s"]) == 0
    rows = [line for line in capsys.readouterr().out.splitlines() if line.startswith("| ") and "%" in line
            and "---" not in line and "query effect" not in line]
    assert len(rows) == len(qe.EFFECTS) == len(seen)
    assert "1.25 % of spread / 0.50°" in rows[0]
    assert np.array_equal(seen[0], img)
    grey = to_grey(img)
    for e, s in zip(qe.EFFECTS[1:], seen[1:]):
        ref = img if e.name.startswith("white balance") else grey  # colour effects keep the colour
        assert s.shape == ref.shape and not np.array_equal(s, ref), e.name
