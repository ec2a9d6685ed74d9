"""acesel_lab/diagnostics/ablation_table.py: the ablation's rows, paired by seed."""
from __future__ import annotations

import json

from acesel_lab.diagnostics.ablation_table import load_rows, tables


def _row(strategy, seed, p5, p10, med=2.0):
    return {"scene": "room", "curve": strategy, "settings": f"seed={seed},sampling=x",
            "metric": True, "rgb_only": True, "pct_5cm5deg": p5, "pct_10cm5deg": p10,
            "med_cm": med, "med_pct_spread": 1.0, "iterations": 1000 + seed,
            "memory_labels": {"depth": 10, "triangulated": 20, "head": 30}}


def test_rows_are_paired_by_seed_against_the_reference(tmp_path):
    rows = [_row("attention_edge", 0, 40, 60), _row("attention_edge", 1, 50, 70),
            _row("random", 0, 44, 62), _row("random", 1, 46, 80), _row("random", 2, 90, 90),
            {**_row("cpu_wide", 0, 0, 0), "curve": "wide"}]  # not a strategy: left out
    for i, r in enumerate(rows):
        (tmp_path / f"{i}.json").write_text(json.dumps(r))
    got = load_rows([tmp_path])
    assert sorted((r["curve"], r["seed"]) for r in got) == [
        ("attention_edge", 0), ("attention_edge", 1), ("random", 0), ("random", 1), ("random", 2)]
    text = tables(got, "attention_edge")
    lines = text.splitlines()
    assert "| room RGB-only | random | 0,1,2 | 60.0 (44-90) | 77.3 (62-90) | 2.00 cm | 1001 |" \
           " 10 / 20 / 30 |" in lines
    # seed 2 has no reference map: the pairing takes seeds 0 and 1 only
    assert "| room RGB-only | random | 0,1 | +0.0 (-4 to +4) | +6.0 (+2 to +10) |" in lines
