"""The site benchmark (acesel_lab/diagnostics/site_bench.py) on the site tests' corridor (two
cells) with their few-second schedule, in this process only (no Ray): the single map, the site,
the latency part and the report, their counts those of the input, their accuracy that of their
queries asked again, their times and sizes those of their cells and files, the cached parts
reused; and the projections' arithmetic on planted numbers."""
from __future__ import annotations

import csv
import json
from types import SimpleNamespace

import numpy as np
import pytest

from acesel_ros.core.encoder import DEFAULT_WEIGHTS
from acesel_ros.site.manifest import read_site
from acesel_lab.diagnostics import site_bench as sb
from acesel_lab.diagnostics import site_bench_report as rep
from site_scene import CELL_SIZE, N_FRAMES, OVERLAP, SCHEDULE, corridor_poses

N_TEST, QUERIES = 8, 4
SETS = [a for k, v in SCHEDULE.items() if k not in ("device", "sampling")
        for a in ("--set", f"{k}={v}")]


def _corridor_with_queries(root):
    """The site tests' corridor (site_scene.py, seed 5) as an ACE SCENE: its mapping walk in
    train/, N_TEST more views along the same walk (another draw of the wander) in test/."""
    from acesel_lab.scenes.synthetic import RoomSpec, build_room, default_K, render_frames
    from acesel_ros.data.ace_layout import write_ace_folder
    from site_scene import ROOM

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


def _share_of(pct, n: int) -> bool:
    """Whether `pct` is the percentage of some count of n queries (as the bench rounds it)."""
    return any(float(pct) == round(100.0 * i / n, 1) for i in range(n + 1))


def _scored(results, frames) -> dict:
    """The accuracy fields of the bench from per-query results (ok, pose), counted here."""
    from acesel_ros.core.geometry import pose_error

    errs = np.array([pose_error(r.pose, f.pose) if r.ok else (np.inf, np.inf)
                     for r, f in zip(results, frames)])
    rot, tr = errs.T
    return {"frames_test": len(frames), "localized": sum(r.ok for r in results),
            "pct_5cm5deg": round(100.0 * float(np.sum((tr < 0.05) & (rot < 5))) / len(frames), 1),
            "pct_10cm5deg": round(100.0 * float(np.sum((tr < 0.10) & (rot < 5))) / len(frames), 1),
            "med_cm": round(float(np.median(tr)) * 100.0, 2)}


@pytest.fixture(scope="module")
def replayed(bench):
    """The bench's queries asked again here, one by one, of its single map and its site (with
    the same settings and one torch thread, as the bench ran them: the same poses)."""
    import torch

    from acesel_ros.core.localizer import Localizer
    from acesel_ros.data.ace_layout import read_ace_folder
    from acesel_ros.site.localizer import SiteLocalizer

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        test = read_ace_folder(bench.scene, "test")
        (single_map,) = (bench.out / "maps").glob("single__*.acesel")
        single = Localizer(single_map, device="cpu")
        out = {"frames": test, "single": [single.localize(f.load_image(), f.K) for f in test]}
        for mode in ("retrieval", "sequence"):
            loc = SiteLocalizer(bench.out / "sites" / bench.runs["site"]["site"], device="cpu")
            out[mode] = []
            for f in test:
                r = loc.localize(f.load_image(), f.K)
                if mode == "sequence" and r.ok:
                    loc.set_prior(r.pose)  # the last confident pose: the next query's prior
                out[mode].append(r)
        return SimpleNamespace(**out, single_map=single_map)
    finally:
        torch.set_num_threads(threads)


def test_the_single_map_and_the_site_hold_the_numbers_of_their_queries(bench, replayed):
    frames = replayed.frames
    assert len(frames) == N_TEST
    single = bench.runs["single"]
    assert single["cells"] == 1 and single["frames_train"] == N_FRAMES
    assert single["buffer"] == SCHEDULE["buffer_size"] and single["wall_s"] > 0
    assert single["map_mb"] == round(replayed.single_map.stat().st_size / 1e6, 2)
    want = _scored(replayed.single, frames)
    assert {k: single[k] for k in want} == pytest.approx(want, abs=0.011), (single, want)
    assert single["localized"] >= N_TEST // 2 and single["query_ms"] > 0

    site = bench.runs["site"]
    folder = bench.out / "sites" / site["site"]
    m = read_site(folder)
    assert site["cells"] == 2 and site["workers"] == 0 and site["resumed_cells"] == 0
    assert site["frames_train"] == N_FRAMES and site["threads_per_task"] == 1
    # the cells as the manifest has them: every mapping frame the core of one cell
    assert site["cell_times"] == [
        {"name": c.name, "status": "done", "frames": len(c.frames),
         "core_frames": len(c.core_frames), "time_s": c.time_s,
         "centre": [round(v, 2) for v in c.centre]} for c in m.cells]
    assert sum(c["core_frames"] for c in site["cell_times"]) == N_FRAMES
    # the times: in this process, no Ray start or stop; the wall time is the cells' and the rest
    times = [c["time_s"] for c in site["cell_times"]]
    assert all(t > 0 for t in times) and site["cell_sum_s"] == pytest.approx(sum(times), abs=0.15)
    assert site["cell_max_s"] == max(times) and site["cell_sum_s"] <= site["wall_s"]
    assert site["ray_start_s"] == 0.0 and site["ray_stop_s"] == 0.0
    assert site["serial_s"] == pytest.approx(site["wall_s"] - site["cell_sum_s"], abs=0.16)
    files = [m.map_path(c) for c in m.cells] + [folder / m.retrieval]
    assert site["site_mb"] == round(sum(p.stat().st_size for p in files) / 1e6, 2)
    for mode in ("retrieval", "sequence"):
        a, results = site[mode], getattr(replayed, mode)
        want = _scored(results, frames)
        assert {k: a[k] for k in want} == pytest.approx(want, abs=0.011), (mode, a, want)
        tried = [len(r.cells_tried) for r in results]
        assert a["cells_tried_mean"] == round(float(np.mean(tried)), 2)
        assert a["cells_tried_max"] == max(tried) <= 2
        assert a["loads"] == len({c for r in results for c in r.cells_tried})
        assert a["evictions"] == 0
        assert a["by_prior"] == sum("prior" in r.chosen_by for r in results)
        assert a["by_retrieval"] == sum("retrieval" in r.chosen_by for r in results)
        assert a["query_ms"] > 0
        row = _of(bench.rows, "site", mode)[0]  # the report's row holds the same numbers
        assert {k: float(row[k]) for k in want} == {k: float(a[k]) for k in want}
    r, s = site["retrieval"], site["sequence"]
    assert r["by_prior"] == 0 and r["by_retrieval"] == N_TEST  # no prior: every query retrieves
    assert r["localized"] >= N_TEST // 2, r  # the corridor's memory localizes most queries
    # in sequence, every query after the first confident pose goes to the prior first
    first_ok = next(i for i, x in enumerate(replayed.sequence) if x.ok)
    assert s["by_prior"] == N_TEST - 1 - first_ok


def test_latency_has_rows_for_each_cell_count_and_runs_only_chosen_cells(bench):
    from acesel_ros.core import mapfile
    from acesel_ros.core.errors import InputError
    from acesel_ros.data.ace_layout import read_ace_folder
    from acesel_ros.site.options import SiteOptions

    folder = bench.out / "sites" / bench.runs["site"]["site"]
    m = read_site(folder)
    # the queries: the test frames inside the first cell's bounds (grown by the prior margin)
    lo, hi = (np.asarray(v) for v in (m.cells[0].bounds_min, m.cells[0].bounds_max))
    grow = SiteOptions.prior_margin_m
    inside = [f for f in read_ace_folder(bench.scene, "test")
              if np.all(lo - grow <= f.pose[:3, 3]) and np.all(f.pose[:3, 3] <= hi + grow)]
    assert 0 < len(inside) < N_TEST
    queries = min(len(inside), QUERIES)
    lat = _of(bench.rows, "latency")
    assert sorted({(int(r["cells_available"]), r["mode"]) for r in lat}) == [
        (1, "retrieval"), (1, "sequence"), (2, "retrieval"), (2, "sequence")]
    for r in lat:
        k = int(r["cells_available"])
        assert int(r["queries"]) == queries and float(r["query_ms"]) > 0
        assert r["cells"] == ",".join(c.name for c in m.cells[:k])  # the first cell, then nearest
        # at most cells_per_query (2) cells by retrieval, and as many by the prior before it
        assert 1 <= float(r["cells_tried_mean"]) <= int(r["cells_tried_max"]) <= min(
            k, 4 if r["mode"] == "sequence" else 2)
        assert int(r["loads"]) <= k and int(r["evictions"]) == 0
        if k == 1:  # one cell available: it runs every query, loaded once
            assert (float(r["cells_tried_mean"]), int(r["cells_tried_max"]), int(r["loads"])) == (
                1.0, 1, 1)
        if r["mode"] == "retrieval":
            assert (int(r["by_prior"]), int(r["by_retrieval"])) == (0, queries)
        else:  # the first query has no prior; each query goes to the prior, retrieval or both
            assert int(r["by_retrieval"]) >= 1 and int(r["by_prior"]) <= queries - 1
            assert queries <= int(r["by_prior"]) + int(r["by_retrieval"]) <= 2 * queries
        assert _share_of(r["ok_pct"], queries), r
    # the same queries at every cell count, and in the single map
    one = _of(bench.rows, "latency_single")
    assert len(one) == 1 and float(one[0]["query_ms"]) > 0 and int(one[0]["queries"]) == queries
    assert _share_of(one[0]["ok_pct"], queries), one
    # the synthetic search sets: this site's frames per cell and descriptor length
    search = {int(r["cells"]): r for r in _of(bench.rows, "retrieval_search")}
    assert sorted(search) == [2, 10, 100, 1000]
    per_cell = int(np.round(np.mean([len(c.frames) for c in m.cells if c.status == "done"])))
    dims = mapfile.read_header(folder / m.retrieval, "retrieval file",
                               InputError).tensors["descriptors"].shape[1]
    for n, r in search.items():
        assert (int(r["frames"]), int(r["frames_per_cell"]), int(r["dims"])) == (
            n * per_cell, per_cell, dims), r
        assert int(r["measured_cells"]) == 2 and float(r["search_ms"]) > 0
        assert float(r["index_mb"]) == round(n * per_cell * dims * 4 / 1e6, 2)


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
