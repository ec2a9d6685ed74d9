"""The site benchmark (acesel_lab/diagnostics/site_bench.py) on the site tests' corridor (two
cells) with their few-second schedule, in this process only (no Ray): the single map, the site,
the latency part and the report, their numbers in range, the cached parts reused; and the
projections' arithmetic on planted numbers."""
from __future__ import annotations

import csv
import json
from types import SimpleNamespace

import numpy as np
import pytest

from acesel_ros.core.encoder import DEFAULT_WEIGHTS
from acesel_lab.diagnostics import site_bench as sb
from acesel_lab.diagnostics import site_bench_report as rep
from site_scene import CELL_SIZE, OVERLAP, SCHEDULE, corridor_poses

N_TEST, QUERIES = 8, 4
SETS = [a for k, v in SCHEDULE.items() if k not in ("device", "sampling")
        for a in ("--set", f"{k}={v}")]


def _corridor_with_queries(root):
    """The site tests' corridor (site_scene.py, seed 5) as an ACE SCENE: its mapping walk in
    train/, N_TEST more views along the same walk (another draw of the wander) in test/."""
    from acesel_lab.scenes.synthetic import RoomSpec, build_room, default_K, render_frames
    from acesel_ros.data.ace_layout import write_ace_folder
    from site_scene import N_FRAMES, ROOM

    rng = np.random.default_rng(5)
    quads = build_room(rng, RoomSpec(size=ROOM, n_boxes=0, n_posters=10, plain_fraction=0.0))
    height, width = 96, 128
    K = default_K(height, width)
    train = render_frames(quads, corridor_poses(rng, N_FRAMES), K, height, width, "map_")
    test = render_frames(quads, corridor_poses(np.random.default_rng(17), N_TEST), K, height,
                         width, "query_")
    write_ace_folder(train, root / "train")
    write_ace_folder(test, root / "test")
    return root


def _args(out, scene, *extra):
    return ["--out", str(out), "--folder", str(scene), "--preset", "cpu", "--overhead-preset", "cpu",
            *SETS, "--sampling", "random", "--device", "cpu", "--threads", "1",
            "--cell-size", str(CELL_SIZE), "--overlap", str(OVERLAP),
            "--latency-queries", str(QUERIES), *extra]


@pytest.fixture(scope="module")
def bench(tmp_path_factory):
    if not DEFAULT_WEIGHTS.is_file():
        pytest.skip(f"default encoder weights {DEFAULT_WEIGHTS.name} not built yet")
    import torch

    threads = torch.get_num_threads()
    root = tmp_path_factory.mktemp("site_bench")
    scene = _corridor_with_queries(root / "scene")
    out = root / "out"
    try:
        assert sb.main(_args(out, scene, "--parts", "single,site,latency")) == 0
    finally:
        torch.set_num_threads(threads)
    rows = list(csv.DictReader((out / "site_bench.csv").open()))
    runs = {p.stem.split("__")[0]: json.loads(p.read_text()) for p in (out / "runs").glob("*.json")}
    return SimpleNamespace(out=out, scene=scene, rows=rows, runs=runs)


def _of(rows, part, mode=None):
    return [r for r in rows if r["part"] == part and (mode is None or r["mode"] == mode)]


def test_the_single_map_and_the_site_hold_sensible_numbers(bench):
    single = bench.runs["single"]
    assert single["cells"] == 1 and single["wall_s"] > 0 and single["map_mb"] > 0
    assert single["frames_test"] == N_TEST and single["query_ms"] > 0
    assert 0 <= single["pct_5cm5deg"] <= single["pct_10cm5deg"] <= 100
    site = bench.runs["site"]
    assert site["cells"] == 2 and site["workers"] == 0 and site["resumed_cells"] == 0
    times = [c["time_s"] for c in site["cell_times"]]
    assert all(t > 0 for t in times) and site["cell_sum_s"] == pytest.approx(sum(times), abs=0.15)
    assert site["cell_max_s"] == max(times) and site["cell_sum_s"] <= site["wall_s"]
    assert site["site_mb"] > 0 and site["serial_s"] >= 0
    r, s = site["retrieval"], site["sequence"]
    assert r["by_prior"] == 0 and r["by_retrieval"] == N_TEST  # no prior: every query retrieves
    assert 1 <= r["cells_tried_mean"] <= 2 and r["cells_tried_max"] <= 2
    if s["localized"]:  # in sequence, every query after a confident pose goes to the prior first
        assert s["by_prior"] >= 1
    assert s["by_prior"] + s["by_retrieval"] >= N_TEST
    for a in (r, s):
        assert a["frames_test"] == N_TEST and 0 <= a["pct_5cm5deg"] <= a["pct_10cm5deg"] <= 100
        assert a["query_ms"] > 0 and a["loads"] >= 1
    assert r["localized"] >= N_TEST // 2, r  # the corridor's memory localizes most queries


def test_latency_has_rows_for_each_cell_count_and_runs_only_chosen_cells(bench):
    lat = _of(bench.rows, "latency")
    assert sorted({(int(r["cells_available"]), r["mode"]) for r in lat}) == [
        (1, "retrieval"), (1, "sequence"), (2, "retrieval"), (2, "sequence")]
    for r in lat:
        k = int(r["cells_available"])
        assert 1 <= int(r["queries"]) <= QUERIES and float(r["query_ms"]) > 0
        # at most cells_per_query (2) cells by retrieval, and as many by the prior before it
        assert 1 <= float(r["cells_tried_mean"]) <= int(r["cells_tried_max"]) <= min(
            k, 4 if r["mode"] == "sequence" else 2)
        assert int(r["loads"]) <= k and len(r["cells"].split(",")) == k
    # the same queries (those inside the first cell) at every cell count, and in the single map
    one = _of(bench.rows, "latency_single")
    assert len(one) == 1 and float(one[0]["query_ms"]) > 0 and 0 <= float(one[0]["ok_pct"]) <= 100
    assert {int(r["queries"]) for r in lat + one} == {int(one[0]["queries"])}
    search = {int(r["cells"]): r for r in _of(bench.rows, "retrieval_search")}
    assert sorted(search) == [2, 10, 100, 1000]
    frames = [int(search[n]["frames"]) for n in sorted(search)]
    assert frames == [n * int(search[2]["frames_per_cell"]) for n in sorted(search)]
    assert all(float(r["search_ms"]) > 0 for r in search.values())


def test_the_projections_are_marked_and_bounded(bench):
    pq = _of(bench.rows, "projected_query")
    assert sorted(int(r["site_cells"]) for r in pq) == [2, 10, 100, 1000]
    assert all(r["projected"] == "True" for r in pq)
    measured = {r["mode"]: float(r["query_ms"]) for r in _of(bench.rows, "latency")
                if r["cells_available"] == "2"}
    own = next(r for r in pq if r["site_cells"] == "2")  # the site's own size: as measured
    assert float(own["retrieval_query_ms"]) == pytest.approx(measured["retrieval"], abs=0.11)
    pm = _of(bench.rows, "projected_mapping")
    site = bench.runs["site"]
    times = [c["time_s"] for c in site["cell_times"]]
    assert {int(r["workers"]) for r in pm} == set(rep.PROJECTED_WORKERS)
    for r in pm:
        assert r["projected"] == "True" and r["from"] == "site"  # no overhead part: no Ray numbers
        n, w, wall = int(r["site_cells"]), int(r["workers"]), float(r["wall_s"])
        serial = site["serial_s"] * n / len(times)
        total = sum(times[i % len(times)] for i in range(n))
        assert serial + max(times) - 0.1 <= wall <= serial + total + 0.1, r
        assert wall >= serial + total / w - 0.1
    md = (bench.out / "site_bench.md").read_text()
    assert "PROJECTED: mapping wall time" in md and "PROJECTED: query time" in md
    assert (bench.out / "site_bench.png").stat().st_size > 1000


def test_a_rerun_reuses_every_part(bench, monkeypatch):
    from acesel_ros.core import trainer
    from acesel_ros.site import localizer

    def refuse(*a, **k):
        raise AssertionError("a cached part ran again")

    monkeypatch.setattr(trainer, "train_map", refuse)
    monkeypatch.setattr(localizer.SiteLocalizer, "localize", refuse)
    before = (bench.out / "site_bench.csv").read_text()
    assert sb.main(_args(bench.out, bench.scene, "--parts", "single,site,latency")) == 0
    assert (bench.out / "site_bench.csv").read_text().count("\n") == before.count("\n")
    assert sb.main(_args(bench.out, bench.scene, "--parts", "overhead", "--report-only")) == 0


def test_bad_overhead_modes_are_refused_with_the_flag(tmp_path, capsys):
    for modes in ("ray1,ray3", "inproc,inproc", ","):
        assert sb.main(["--out", str(tmp_path), "--folder", str(tmp_path),
                        "--overhead-modes", modes]) != 0
        err = capsys.readouterr().err
        assert "--overhead-modes" in err and len(err.strip().splitlines()) == 1, err
    assert not any(tmp_path.iterdir())  # refused before anything ran or was written


def test_makespan_lies_between_the_longest_task_and_the_serial_sum():
    rng = np.random.default_rng(0)
    for _ in range(200):
        times = list(rng.uniform(1, 100, rng.integers(1, 30)))
        for w in (1, 2, 3, 4, 16, 64):
            m = rep.makespan(times, w)
            assert max(times) - 1e-9 <= m <= sum(times) + 1e-9
            assert m >= sum(times) / w - 1e-9
        assert rep.makespan(times, 1) == pytest.approx(sum(times))
        assert rep.makespan(times, len(times)) == pytest.approx(max(times))
    assert rep.makespan([3, 3, 2, 2, 2], 2) == 7.0  # in order, each on the first worker free
    with pytest.raises(ValueError):
        rep.makespan([1.0], 0)


def test_ray_overhead_and_the_projection_reproduce_the_one_worker_run():
    cells = [{"time_s": t} for t in (40.0, 20.0, 30.0)]
    inproc = {"mode": "inproc", "preset": "cpu", "workers": 0, "cells": 3, "wall_s": 100.0,
              "serial_s": 10.0, "ray_start_s": 0.0, "ray_stop_s": 0.0, "cell_times": cells}
    ray1 = dict(inproc, mode="ray1", workers=1, wall_s=112.0, ray_start_s=4.0, ray_stop_s=2.0)
    cost = rep.ray_overhead([inproc, ray1])
    assert cost == {"fixed_s": 6.0, "per_task_s": 2.0, "ratio": 1.12}
    rows = rep.mapping_projections(None, [inproc, ray1])
    one = next(r for r in rows if r["site_cells"] == 3 and r["workers"] == 1)
    assert one["wall_s"] == pytest.approx(112.0)  # the model gives back what it was fitted on
    four = next(r for r in rows if r["site_cells"] == 3 and r["workers"] == 4)
    assert four["wall_s"] == pytest.approx(10.0 + 6.0 + 42.0)  # serial + start/stop + longest
    big = next(r for r in rows if r["site_cells"] == 1000 and r["workers"] == 64)
    assert big["wall_s"] > next(r for r in rows if r["site_cells"] == 100 and r["workers"] == 64)["wall_s"]
    assert "ABOVE the 1.10x target" in rep.summary({"overhead": [inproc, ray1]})


def test_accuracy_counts_the_thresholds_and_the_unlocalized():
    pose = np.eye(4)
    frames = [SimpleNamespace(pose=pose) for _ in range(4)]

    def moved(dx):
        p = np.eye(4)
        p[0, 3] = dx
        return p

    rows = [{"ok": True, "pose": moved(0.02), "time_ms": 10.0},
            {"ok": True, "pose": moved(0.07), "time_ms": 20.0},
            {"ok": True, "pose": moved(0.30), "time_ms": 30.0},
            {"ok": False, "pose": None, "time_ms": 40.0}]
    a = sb.accuracy(rows, frames)
    assert (a["pct_5cm5deg"], a["pct_10cm5deg"], a["localized"]) == (25.0, 50.0, 3)
    assert a["med_cm"] == pytest.approx(18.5) and a["query_ms"] == 25.0
