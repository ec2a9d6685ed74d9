"""acesel-bench's planning, aggregation and report functions on fake rows (no training)."""
from __future__ import annotations

import csv
import io
import math
from pathlib import Path

import numpy as np
import pytest

from acesel_lab.bench import cli, families, outputs, plan
from acesel_lab.bench import report as rep
from acesel_ros.core.errors import InputError


def _row(family, strategy, seed, trans, pct, experiment="strategies", **kw):
    r = {"experiment": experiment, "family": family, "strategy": strategy, "heads": 1, "sigma": 0.3,
         "gamma": 7.0, "preset": "cpu", "seed": seed, "localized_pct": 100.0, "med_rot_deg": trans / 10,
         "med_trans_cm": trans, "pct_5cm5deg": pct, "pct_10cm10deg": pct, "pct_50cm5deg": pct,
         "pct_500cm10deg": 100.0, "map_s": 60.0 + seed, "map_mb": 1.5, "buffer": 1000, "query_ms": 50.0}
    r.update(kw)
    return r


ROWS = ([_row("room_plain", "random", s, t, p)
         for s, t, p in [(0, 10.0, 40.0), (1, 12.0, 50.0), (2, 14.0, 60.0)]]
        + [_row("room_plain", "attention_edge", s, t, p) for s, t, p in [(0, 4.0, 80.0), (1, math.inf, 0.0),
                                                                          (2, 6.0, 85.0)]]
        + [_row("facade", "random", 0, math.inf, 0.0), _row("facade", "attention_edge", 0, 30.0, 20.0)])


def test_aggregate_mean_std_and_non_finite():
    aggs = rep.aggregate(ROWS)
    assert [(a["family"], a["strategy"], a["n"]) for a in aggs] == [
        ("room_plain", "random", 3), ("room_plain", "attention_edge", 3), ("facade", "random", 1),
        ("facade", "attention_edge", 1)]
    r = aggs[0]
    assert r["med_trans_cm_mean"] == pytest.approx(12.0)
    assert r["med_trans_cm_std"] == pytest.approx(2.0)  # sample std of 10, 12, 14
    assert r["pct_10cm10deg_std"] == pytest.approx(10.0)
    assert r["map_s_mean"] == pytest.approx(61.0)
    assert r["seeds"] == "0 1 2"
    ae = aggs[1]  # one seed not localized: left out of mean/std, counted
    assert ae["med_trans_cm_mean"] == pytest.approx(5.0)
    assert ae["med_trans_cm_std"] == pytest.approx(np.std([4.0, 6.0], ddof=1))
    assert ae["med_trans_cm_ninf"] == 1
    assert ae["pct_10cm10deg_mean"] == pytest.approx(55.0)  # percentages stay finite: 0 counts
    assert math.isinf(aggs[2]["med_trans_cm_mean"]) and aggs[2]["med_trans_cm_ninf"] == 1


def test_cells_and_tables():
    aggs = rep.aggregate(ROWS)
    assert rep.cell(aggs[0], "med_trans_cm") == "12.0 ± 2.0"
    assert rep.cell(aggs[1], "med_trans_cm") == "5.0 ± 1.4 (+1 ∞)"
    assert rep.cell(aggs[2], "med_trans_cm") == "∞"
    assert rep.cell(aggs[3], "pct_50cm5deg") == "20.0"  # one run: no ± part
    md = rep.group_table(aggs, ["family", "strategy"], ["med_trans_cm", "pct_10cm10deg"],
                         {"room_plain": "pct_10cm10deg", "facade": "pct_10cm10deg"}, "family")
    lines = md.splitlines()
    assert lines[0] == "| family | strategy | median trans (cm) | 10 cm / 10° % | runs |"
    assert len(lines) == 2 + 4
    # the best of each family in its headline metric is bold (room_plain: attention_edge 55 > 50)
    assert "**55.0 ± 47.7**" in lines[3] and "**" not in lines[2]
    assert "**20.0**" in lines[5] and "**" not in lines[4]


def test_ties_are_not_a_best():
    rows = [_row("facade", s, 0, math.inf, 0.0) for s in ("random", "edge")]
    aggs = rep.aggregate(rows)
    assert rep.best_by(aggs, "pct_50cm5deg") is None
    md = rep.group_table(aggs, ["strategy"], ["pct_50cm5deg"], {"facade": "pct_50cm5deg"}, "family")
    assert "**" not in md
    assert outputs.summary_lines(rows) == ["facade: no single best in pct_50cm5deg"]


def test_grid_table_sigma_gamma():
    rows = [_row("room_plain", "attention_edge", 0, 5.0, 10 * s + g, experiment="sigma_gamma", sigma=s / 10,
                 gamma=float(g)) for s in (1, 2, 3) for g in (5, 7)]
    md = rep.grid_table(rep.aggregate(rows), "sigma", "gamma", "pct_10cm10deg")
    lines = md.splitlines()
    assert lines[0] == "| sigma \\ gamma | 5.0 | 7.0 |"
    assert lines[2] == "| 0.1 | 15.0 | 17.0 |"
    assert lines[4] == "| 0.3 | 35.0 | 37.0 |"


def test_csv_text_round_trip():
    text = rep.csv_text(ROWS)
    back = list(csv.DictReader(io.StringIO(text)))
    assert len(back) == len(ROWS)
    assert back[4]["med_trans_cm"] == "inf" and float(back[0]["med_trans_cm"]) == 10.0


def test_plots_write_pngs(tmp_path):
    aggs = rep.aggregate(ROWS)
    rep.bar_plot(aggs, tmp_path / "bench.png")
    sg = rep.aggregate([_row("facade", "attention_edge", 0, 5.0 + s, 10.0, experiment="sigma_gamma", sigma=s,
                             gamma=g) for s in (0.1, 0.2) for g in (5.0, 7.0)])
    rep.line_plot(sg, tmp_path / "sg.png", "sigma", "gamma", ["med_trans_cm"])
    for name in ("bench.png", "sg.png"):
        data = (tmp_path / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 5000
    assert not list(tmp_path.glob(".*tmp*"))


def _args(*argv):
    return cli.build_parser().parse_args(list(argv))


def test_plan_counts_and_shared_runs():
    args = _args("--families", "room_plain,facade,large,lighting_occluders", "--seeds", "0,1,2",
                 "--preset", "cpu", "--ensemble", "--sigma-gamma", "room_plain")
    runs = plan.plan(args)
    by = {e: [r for r in runs if r["experiment"] == e] for e in ("strategies", "ensemble", "sigma_gamma")}
    assert len(by["strategies"]) == 4 * 4 * 3
    assert len(by["ensemble"]) == 2 * 3 and {r["heads"] for r in by["ensemble"]} == {1, 4}
    assert len(by["sigma_gamma"]) == 5 * 2 * 3
    assert sorted({r["sigma"] for r in by["sigma_gamma"]}) == [0.1, 0.2, 0.3, 0.4, 0.5]
    assert {r["gamma"] for r in by["sigma_gamma"]} == {5.0, 7.0}
    assert {r["preset"] for r in runs} == {"cpu"}
    # K=1 on large and (sigma 0.3, gamma 7) on room_plain are the strategies runs: trained once
    assert len({plan.run_key(r) for r in runs}) == len(runs) - 3 - 3


def test_set_changes_every_run_and_is_reported():
    args = _args("--families", "room_plain", "--set", "attention_iterations=300", "--set", "attention_entropy=0.1")
    assert plan.settings(args) == {"attention_iterations": 300, "attention_entropy": 0.1}
    assert plan.overrides(args) == plan.settings(args)  # no smoke shrinking
    md, _ = outputs.report(ROWS, args)
    assert "changed for every run: {'attention_iterations': 300, 'attention_entropy': 0.1}" in md
    assert "smoke run" not in md


def test_set_nested_sampling_field_reaches_the_config():
    from acesel_ros.cli.common import merge_settings
    from acesel_ros.core.config import preset
    from acesel_ros.core.errors import InputError

    args = _args("--families", "room_plain", "--set", "sampling.random_share=0.3", "--set", "max_iterations=7")
    assert plan.settings(args) == {"sampling": {"random_share": 0.3}, "max_iterations": 7}
    kw = merge_settings(plan.overrides(args), {"sampling": {"strategy": "edge", "sigma": 0.2}})
    cfg = preset("cpu", **kw)
    assert (cfg.sampling.strategy, cfg.sampling.sigma, cfg.sampling.random_share) == ("edge", 0.2, 0.3)
    assert cfg.max_iterations == 7 and cfg.sampling.gamma_px == 7.0
    # plan() takes --set sampling fields as its base (the run labels show them)
    runs = plan.plan(_args("--families", "room_plain", "--set", "sampling.sigma=0.2"))
    assert {r["sigma"] for r in runs} == {0.2}
    for bad in ("sampling.strategy=random", "sampling.nope=1", "loss.x=2"):
        with pytest.raises(InputError, match="--set"):
            plan.settings(_args("--families", "room_plain", "--set", bad))


def test_plan_encoders_experiment(tmp_path):
    a, b = tmp_path / "enc_a.safetensors", tmp_path / "enc_b.safetensors"
    a.write_bytes(b"x")
    b.write_bytes(b"y")
    args = _args("--encoders", f"{a},{b}", "--encoder-families", "room_plain,facade", "--seeds", "0,1")
    runs = plan.plan(args)
    assert len(runs) == 2 * 2 * 2 and {r["experiment"] for r in runs} == {"encoders"}
    assert {r["strategy"] for r in runs} == {"attention_edge"}
    keys = {plan.run_key(r) for r in runs}
    assert len(keys) == 8 and any(k.endswith("_enc_b_seed1") for k in keys)
    # the same configuration without an own encoder is another run
    assert plan.run_key({**runs[0], "encoder": None}) not in keys
    rows = [{**r, "encoder": Path(r["encoder"]).name, "pct_5cm5deg": 10.0 * (r["encoder"] == str(b)),
             "pct_50cm5deg": 50.0} for r in runs]
    md, _ = outputs.report(rows, args)
    assert "### Encoders at equal mapping budget (attention_edge)" in md
    assert "| room_plain | enc_b.safetensors |" in md
    lines = outputs.summary_lines(rows)
    assert "encoders on room_plain (pct_5cm5deg): enc_a.safetensors 0.0 ± 0.0, enc_b.safetensors 10.0 ± 0.0" in lines
    with pytest.raises(InputError, match="encoder weights file not found"):
        plan.plan(_args("--encoders", str(tmp_path / "missing.safetensors")))


def test_report_and_summary_on_fake_rows():
    args = _args("--families", "room_plain,facade", "--seeds", "0,1,2")
    md, aggs = outputs.report(ROWS, args)
    assert "### Sampling strategies at equal training budget" in md
    assert "| room_plain | random | 100.0 ± 0.0 | 1.20 ± 0.20 | 12.0 ± 2.0 |" in md
    lines = outputs.summary_lines(ROWS)
    # room_plain's headline is 5 cm / 5 deg, facade's 50 cm / 5 deg
    assert lines[0] == ("room_plain: best attention_edge (pct_5cm5deg 55.0 ± 47.7); attention_edge "
                        "55.0 ± 47.7 vs random 50.0 ± 10.0")
    assert lines[1].startswith("facade: best attention_edge (pct_50cm5deg 20.0)")
    assert "vs random 0.0" in lines[1]


@pytest.mark.parametrize("argv, msg", [
    (["--families", "moon"], "unknown scene family 'moon'"),
    (["--families", "facade", "--strategies", "sift"], "unknown strategy 'sift'"),
    (["--families", "facade", "--scene", "x"], "--scene cannot be combined"),
    (["--sigma-gamma", "facade", "--sigmas", "0,0.2"], "sigma must be in (0, 1]"),
    (["--families", "facade", "--preset", "cpu,test"], "runs one preset"),
    (["--families", "facade", "--set", "colour=red"], "--set 'colour=red': expected FIELD=VALUE"),
    (["--encoders", "nope.safetensors"], "nope.safetensors: encoder weights file not found"),
])
def test_bad_usage_exits_2(argv, msg, tmp_path, capsys):
    assert cli.main(argv + ["--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert msg in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "scenes").exists()


def test_resume_and_report_only(tmp_path, monkeypatch, capsys):
    """Finished runs are reused; --report-only trains nothing and lists what is missing."""
    calls = []

    def fake_run_one(run, scene, args, map_path):
        calls.append(plan.run_key(run))
        return _row(run["family"], run["strategy"], run["seed"], 10.0 + run["seed"], 50.0)

    monkeypatch.setattr(families, "run_one", fake_run_one)
    small = ["--height", "36", "--train", "4", "--test", "3", "--out", str(tmp_path), "--quiet"]
    assert cli.main(["--families", "room_plain", "--strategies", "random", "--seeds", "0,1"] + small) == 0
    assert len(calls) == 2
    assert cli.main(["--families", "room_plain", "--strategies", "random", "--seeds", "0,1,2"] + small) == 0
    assert len(calls) == 3  # seeds 0 and 1 reused, seed 2 trained
    capsys.readouterr()
    assert cli.main(["--families", "room_plain", "--strategies", "random,edge", "--seeds", "0,1,2",
                       "--report-only"] + small) == 0
    assert len(calls) == 3  # nothing trained
    md = (tmp_path / "bench.md").read_text()
    assert "| room_plain | random | 100.0 ± 0.0 | 1.10 ± 0.10 | 11.0 ± 1.0 |" in md
    assert "Not yet run (3;" in md and "`room_plain_edge_k1_s0.3_g7_cpu_seed2`" in md
    assert cli.main(["--families", "facade", "--report-only"] + small) == 2
    assert not list((tmp_path / "scenes").glob("facade*"))  # nothing generated to report nothing
    assert "none of the 4 planned runs is finished" in capsys.readouterr().err
