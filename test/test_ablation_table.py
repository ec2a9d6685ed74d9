"""acesel_lab/diagnostics/ablation_table.py: the ablation's rows, paired by seed."""
from __future__ import annotations

import json

from acesel_lab.diagnostics.ablation_table import load_memory_rows, load_rows, pool_folds, tables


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


def _mc(scene, seed, selection, p5, p10, rows=50_000):
    return {"scene": scene, "seed": seed, "sampling": "random", "selection": selection,
            "rows": rows, "pct_5cm5deg": p5, "pct_10cm5deg": p10, "med_cm": 3.0,
            "iterations": 500, "depth": 1, "triangulated": 2, "head": 3}


def test_memory_choice_runs_become_one_configuration_per_buffer_and_selection(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    a.mkdir()
    b.mkdir()
    (a / "room__s0__rgb.json").write_text(json.dumps(
        [_mc("room", 0, "random", 40, 60), _mc("room", 0, "frames", 50, 70),
         _mc("room", 0, "random", 90, 90, rows=200_000), _mc("room", 0, "distinct", 0, 0)]))
    (a / "hall__s0__rgb.json").write_text(json.dumps([_mc("hall", 0, "random", 80, 90)]))
    (b / "room__s0__rgb.json").write_text(json.dumps([_mc("room", 0, "random", 30, 50)]))
    (b / "room__s1__rgb.json").write_text(json.dumps([_mc("room", 1, "random", 36, 58)]))
    (b / "hall__s0.json").write_text(json.dumps([_mc("hall", 0, "random", 70, 80)]))
    rows = load_memory_rows([("A", a), ("B", b)], 50_000, ["random", "frames"])
    got = sorted((r["curve"], r["input"], r["seed"]) for r in rows)
    assert got == [("A, frames", "room RGB-only", 0), ("A, random", "hall RGB-only", 0),
                   ("A, random", "room RGB-only", 0), ("B, random", "hall", 0),
                   ("B, random", "room RGB-only", 0), ("B, random", "room RGB-only", 1)]
    lines = tables(rows, "A, random").splitlines()
    assert "| room RGB-only | B, random | 0,1 | 33.0 (30-36) | 54.0 (50-58) | 3.00 cm | 500 |" \
           " 1 / 2 / 3 |" in lines
    assert "| room RGB-only | B, random | 0 | -10.0 (-10 to -10) | -10.0 (-10 to -10) |" in lines
    # "hall" (depth) for B and "hall RGB-only" for A are two inputs: no input has all three
    # configurations but room RGB-only, so there is no mean over inputs
    assert not any("mean over" in line for line in lines)
    (b / "hall__s0__rgb.json").write_text(json.dumps([_mc("hall", 0, "random", 70, 80)]))
    (a / "hall__s0__rgb.json").write_text(json.dumps(
        [_mc("hall", 0, "random", 80, 90), _mc("hall", 0, "frames", 84, 92)]))
    lines = tables(load_memory_rows([("A", a), ("B", b)], 50_000, ["random", "frames"]),
                   "A, random").splitlines()
    # room: seed 0 only (A has no seed 1); hall: seed 0. B: (30 + 70) / 2, (50 + 80) / 2
    assert "| B, random | 50.0 | 65.0 |" in lines
    assert "| A, frames | 67.0 | 81.0 |" in lines


def test_a_recorded_rgb_only_outranks_the_file_name(tmp_path):
    (tmp_path / "yard__s0.json").write_text(json.dumps([{**_mc("yard", 0, "random", 1, 2),
                                                         "rgb_only": True, "metric": False}]))
    (tmp_path / "hall__s0__rgb.json").write_text(json.dumps([{**_mc("hall", 0, "random", 1, 2),
                                                             "rgb_only": False}]))
    rows = load_memory_rows([("A", tmp_path)], 50_000)
    assert sorted((r["input"], r["rgb_only"], r["metric"]) for r in rows) == [
        ("hall", False, True), ("yard RGB-only", True, False)]


def test_a_captures_folds_pool_into_one_input_weighted_by_queries(tmp_path):
    def fold(k, seed, p10, frames=4):
        return {**_mc(f"fern_every3_at{k}", seed, "random", p10 / 2, p10), "frames_test": frames,
                "metric": False, "rgb_only": True, "med_pct_spread": float(k)}
    (tmp_path / "f0.json").write_text(json.dumps([fold(0, 0, 50), fold(0, 1, 100)]))
    (tmp_path / "f1.json").write_text(json.dumps([fold(1, 0, 25), fold(1, 1, 0)]))
    (tmp_path / "f2.json").write_text(json.dumps([fold(2, 0, 100, frames=8)]))  # seed 1 lacks it
    (tmp_path / "fox.json").write_text(json.dumps([{**_mc("fox", 0, "random", 10, 20),
                                                    "rgb_only": True, "metric": False}]))
    rows = pool_folds(load_memory_rows([("A", tmp_path)], 50_000))
    got = {(r["input"], r["seed"]): r for r in rows}
    assert sorted(got) == [("fern, 3 folds RGB-only", 0), ("fox RGB-only", 0)]
    fern = got[("fern, 3 folds RGB-only", 0)]
    # (4 * 50 + 4 * 25 + 8 * 100) / 16 queries, not the folds' plain mean of 58.3
    assert fern["pct_10cm5deg"] == 68.75 and fern["pct_5cm5deg"] == 34.375
    assert fern["frames_test"] == 16 and fern["med_pct_spread"] == 1.0
    assert got[("fox RGB-only", 0)]["pct_10cm5deg"] == 20
