"""The site localizer (site/localizer.py) on the tests' three-room site (conftest `tiny_site`):
retrieval picks the room's cell, a prior picks the cells around it, the loaded cells stay within
their cap, one encoder serves every cell, and a bad cell or site is refused in one line."""
from __future__ import annotations

import csv
import json
import shutil
import time
from collections import Counter

import numpy as np
import pytest

from acesel_ros.core import localizer as core_localizer
from acesel_ros.core.encoder import DEFAULT_WEIGHTS, FastEncoder, load_encoder, save_encoder
from acesel_ros.core.errors import InputError
from acesel_ros.core.geometry import pose_error
from acesel_ros.core.mapcheck import check_map
from acesel_ros.data.ace_layout import read_ace_folder
from acesel_ros.site import localizer as site_localizer
from acesel_ros.site.localizer import SiteLocalizer, SiteResult
from acesel_ros.site.manifest import read_site
from acesel_ros.site.options import SiteOptions
from tiny_site import ORIGIN

pytestmark = pytest.mark.skipif(not DEFAULT_WEIGHTS.is_file(), reason=(
    f"default encoder weights {DEFAULT_WEIGHTS.name} not built yet"))


@pytest.fixture(scope="module")
def queries(tiny_site):
    """Per room, its query frames."""
    frames = read_ace_folder(tiny_site.scene, "test")
    rooms = range(len(tiny_site.cells))
    return [[f for f in frames if tiny_site.room_of(f.name) == r] for r in rooms]


def _loc(tiny_site, **kw):
    return SiteLocalizer(tiny_site.site, device="cpu", **kw)


def _cell_holding(site, position, margin=0.0) -> str:
    """The one done cell whose camera bounds (grown by `margin`) hold `position`."""
    m = read_site(site)
    p = np.asarray(position, dtype=np.float64)
    inside = [c.name for c in m.cells if c.status == "done"
              and np.all(np.asarray(c.bounds_min) - margin <= p)
              and np.all(p <= np.asarray(c.bounds_max) + margin)]
    assert len(inside) == 1, (position, inside)
    return inside[0]


def _best_cell_by_appearance(loc, f, cells) -> str:
    """Of `cells`, the one holding the mapping frame whose descriptor is nearest the query's
    (computed here from the descriptors, not by the index's ranking)."""
    idx = loc.retrieval
    grey, _ = core_localizer.query_image(f.load_image(), f.K, idx.image_height)
    d = idx.describe(core_localizer.encode_query(loc.encoder, grey, loc.device))
    want = {idx.cell_names.index(c) for c in cells}
    held = [i for i in range(idx.frames) if want & set(idx.frame_cells[i].tolist())]
    best = max(held, key=lambda i: float(idx.descriptors[i] @ d))
    return next(idx.cell_names[c] for c in idx.frame_cells[best] if int(c) in want)


def test_without_a_prior_retrieval_finds_each_rooms_cell_and_the_pose(tiny_site, queries):
    # no pose is strong enough to end a query early: both retrieved cells run
    loc = _loc(tiny_site, max_loaded_cells=4, cells_per_query=2, stop_inliers=10**9)
    errors = []
    for room, frames in enumerate(queries):
        for f in frames[:3]:
            r = loc.localize(f.load_image(), f.K)
            assert isinstance(r, SiteResult) and r.chosen_by == "retrieval"
            assert r.ok and r.cell == tiny_site.cells[room], (f.name, r.cell, r.inliers)
            assert r.cells_tried[0] == tiny_site.cells[room] and len(r.cells_tried) == 2
            assert loc.active_cell == r.cell
            errors.append(pose_error(r.pose, f.pose)[1])
            assert r.covariance.shape == (6, 6) and r.time_ms > 0
            assert {"encoder_ms", "retrieval_ms", "cells_ms", "ransac_ms"} <= set(r.timings)
    assert np.median(errors) < 0.1, errors
    c = loc.counters()
    assert c.by_retrieval == 9 and c.by_prior == 0 and c.loads == 3 and c.evictions == 0
    assert "c003" not in c.loaded  # the failed cell is never loaded


def test_one_encoder_serves_every_cell_and_the_query_is_encoded_once(tiny_site, queries,
                                                                     monkeypatch):
    loc = _loc(tiny_site, cells_per_query=3, stop_inliers=10**9)
    calls = []
    encode = loc._encode
    monkeypatch.setattr(loc, "_encode", lambda grey: calls.append(grey.shape) or encode(grey))
    f = queries[1][0]
    r = loc.localize(f.load_image(), f.K)
    assert r.ok and len(r.cells_tried) == 3 and calls == [(240, 320)]
    for name in loc.loaded_cells():
        assert loc.cell(name).encoder is loc.encoder


def test_a_strong_pose_ends_the_query_and_a_weaker_one_lets_the_next_cell_run(tiny_site,
                                                                              queries):
    f = queries[1][0]
    full = _loc(tiny_site, cells_per_query=2, stop_inliers=10**9).localize(f.load_image(), f.K)
    assert full.ok and len(full.cells_tried) == 2 and full.cells_tried[0] == full.cell
    strong = full.inliers
    # the first cell's pose reaches stop_inliers: the second cell never runs, same pose
    r = _loc(tiny_site, cells_per_query=2, stop_inliers=strong).localize(f.load_image(), f.K)
    assert r.ok and r.cells_tried == (full.cell,) and r.inliers == strong
    np.testing.assert_allclose(r.pose, full.pose)
    # one inlier short of it: the pose is still confident, but the next cell runs as well
    r = _loc(tiny_site, cells_per_query=2, stop_inliers=strong + 1).localize(f.load_image(), f.K)
    assert r.ok and r.cells_tried == full.cells_tried and r.cell == full.cell
    with pytest.raises(InputError, match="stop_inliers: expected an integer >= 1, got 0"):
        _loc(tiny_site, stop_inliers=0)


def test_the_loaded_cells_never_exceed_the_cap_and_loads_are_counted(tiny_site, queries,
                                                                     monkeypatch):
    loc = _loc(tiny_site, max_loaded_cells=2, cells_per_query=1)
    peak = []
    build = core_localizer.Localizer.from_checked.__func__

    def counting(cls, *a, **kw):
        peak.append(len(loc.loaded_cells()) + 1)  # the one being built joins those kept
        return build(cls, *a, **kw)

    monkeypatch.setattr(core_localizer.Localizer, "from_checked", classmethod(counting))
    walk = [0, 1, 2, 2, 0, 1]  # rooms, in this order
    for room in walk:
        f = queries[room][1]
        r = loc.localize(f.load_image(), f.K)
        assert r.ok and r.cell == tiny_site.cells[room]
        assert r.cells_tried == (r.cell,)  # one cell ran, whatever the site's size
        assert len(loc.loaded_cells()) <= 2
        assert loc.loaded_cells()[-1] == r.cell  # most recently used last
    c = loc.counters()
    # loads: 0, 1, 2 (evicts 0), -, 0 (evicts 1), 1 (evicts 2)
    assert (c.loads, c.evictions) == (5, 3) and len(peak) == 5 and max(peak) <= 2
    assert c.loaded == ("c000", "c001")
    with pytest.raises(InputError, match="max_loaded_cells: expected an integer >= 1"):
        _loc(tiny_site, max_loaded_cells=0)
    with pytest.raises(InputError, match="cells_per_query"):
        _loc(tiny_site, cells_per_query=True)


def test_in_the_background_a_query_never_waits_for_a_cell_and_a_later_one_has_it(
        tiny_site, queries, monkeypatch):
    """The node's way (background=True): loads take 2 s here; the first query waits (nothing is
    loaded), a query for another room answers at once from the loaded cell while its own loads
    on the loader's thread, and a query after the load runs it."""
    build = core_localizer.Localizer.from_checked.__func__
    threads = []

    def slow(cls, *a, **kw):
        import threading

        threads.append(threading.current_thread().name)
        time.sleep(2.0)
        return build(cls, *a, **kw)

    monkeypatch.setattr(core_localizer.Localizer, "from_checked", classmethod(slow))
    loc = _loc(tiny_site, max_loaded_cells=1, cells_per_query=1, background=True)
    try:
        f0, f1 = queries[0][1], queries[1][1]
        first = loc.localize(f0.load_image(), f0.K)
        assert first.ok and first.cell == tiny_site.cells[0] and first.time_ms >= 2000
        loc.clear_prior()
        r = loc.localize(f1.load_image(), f1.K)  # its cell is not loaded: no waiting
        assert r.time_ms < 1500, r.time_ms
        assert r.cells_loading == (tiny_site.cells[1],) and r.cells_tried == (tiny_site.cells[0],)
        assert not r.ok  # the loaded cell is the other room's
        deadline = time.monotonic() + 20
        while loc.loaded_cells() != (tiny_site.cells[1],):
            assert time.monotonic() < deadline, loc.counters()
            time.sleep(0.05)
        again = loc.localize(f1.load_image(), f1.K)
        assert again.ok and again.cell == tiny_site.cells[1] and again.cells_loading == ()
        assert again.time_ms < 1500
        c = loc.counters()
        assert c.loads == 2 and c.evictions == 1 and c.answered_while_loading == 1
        assert c.load_ms_max >= 2000 and set(threads) == {"cell-loader"}
        values = dict(loc.diagnostic_values())
        assert values["cell_loads"] == "2" and int(values["cell_load_ms_max"]) >= 2000
        assert values["queries_while_cell_loading"] == "1"
    finally:
        loc.close()


def test_a_prior_picks_the_cells_around_it_and_retrieval_takes_over_where_they_fail(
        tiny_site, queries, monkeypatch):
    loc = _loc(tiny_site, cells_per_query=2)
    f2 = queries[2][0]
    assert loc.cells_near(f2.pose) == ["c002"]
    between = ORIGIN + [8.0, 2.5, 1.4]  # between rooms 0 and 1, beyond the margin
    assert loc.cells_near(between) == []
    assert loc.cells_near(ORIGIN + [5.2, 2.5, 1.4]) == ["c000"]  # outside the cameras, inside the margin

    def no_retrieval(*a, **kw):
        raise AssertionError("retrieval ran although the prior's cell localized")

    with monkeypatch.context() as m:
        m.setattr(loc.retrieval, "top_cells", no_retrieval)
        loc.set_prior(f2.pose)
        r = loc.localize(f2.load_image(), f2.K)
        assert r.ok and r.cell == "c002" and r.cells_tried == ("c002",) and r.chosen_by == "prior"
        assert loc.loaded_cells() == ("c002",)
        # an explicit prior for one query, the stored one stays
        f0 = queries[0][0]
        r = loc.localize(f0.load_image(), f0.K, prior=f0.pose[:3, 3])
        assert r.ok and r.cells_tried == ("c000",) and loc.prior is not None
        np.testing.assert_allclose(loc.prior, f2.pose[:3, 3])
    # a prior in room 0 for an image of room 1: the prior's cell fails, retrieval finds room 1
    f1 = queries[1][0]
    loc.set_prior(queries[0][0].pose)
    r = loc.localize(f1.load_image(), f1.K)
    assert r.ok and r.cell == "c001" and r.chosen_by == "prior+retrieval"
    assert r.cells_tried[0] == "c000" and r.cells_tried[1] == "c001"
    assert "c000" not in r.cells_tried[1:]  # retrieval does not try a cell again
    # no cell around the prior: retrieval alone
    loc.set_prior(between)
    r = loc.localize(f1.load_image(), f1.K)
    assert r.ok and r.cell == "c001" and r.chosen_by == "prior+retrieval"
    loc.clear_prior()
    assert loc.prior is None and loc.localize(f1.load_image(), f1.K).chosen_by == "retrieval"
    with pytest.raises(InputError, match="prior: expected a 4x4 pose or an x, y, z position"):
        loc.set_prior([1.0, np.nan, 0.0])
    c = loc.counters()
    assert c.by_prior == 4 and c.by_retrieval == 3


def test_one_cell_a_frame_the_next_frame_goes_on_with_retrieval(tiny_site, queries):
    loc = _loc(tiny_site, cells_per_query=2, cells_per_frame=1)
    f0, f1 = queries[0][0], queries[1][0]
    loc.set_prior(f0.pose)  # the prior in room 0, the images of room 1
    first = loc.localize(f1.load_image(), f1.K)
    assert not first.ok and first.cells_tried == ("c000",) and first.chosen_by == "prior"
    second = loc.localize(f1.load_image(), f1.K)  # the prior's cell failed: retrieval, one cell
    assert second.ok and second.cells_tried == ("c001",) and second.chosen_by == "retrieval"
    loc.set_prior(second.pose)
    third = loc.localize(f1.load_image(), f1.K)
    assert third.ok and third.cells_tried == ("c001",) and third.chosen_by == "prior"
    # without the limit the first query runs on into retrieval
    free = _loc(tiny_site, cells_per_query=2)
    free.set_prior(f0.pose)
    r = free.localize(f1.load_image(), f1.K)
    assert r.ok and r.cells_tried[0] == "c000" and r.cell == "c001" and len(r.cells_tried) >= 2
    with pytest.raises(InputError, match="cells_per_frame: expected an integer >= 0"):
        _loc(tiny_site, cells_per_frame=-1)


def test_one_cell_a_frame_holds_while_a_chosen_cell_loads(tiny_site, queries):
    """The prior's nearest cell is not loaded (skipped) and the next one, loaded, fills the
    frame's one cell: the query ends there, not in the loaded-cells fallback (which needs
    the retrieval the cap left out)."""
    loc = _loc(tiny_site, max_loaded_cells=3, cells_per_query=2, cells_per_frame=1,
               prior_margin_m=30.0, background=True)
    try:
        assert loc.cell("c000") is not None and loc.cell("c002") is not None
        f1 = queries[1][0]
        near = loc.cells_near(f1.pose)
        assert near[0] == "c001" and "c001" not in loc.loaded_cells()
        # an image of the third room: the cell run (near[1]) finds nothing, its own is loaded
        other = next(c for c in ("c000", "c002") if c != near[1])
        f = queries[tiny_site.cells.index(other)][0]
        loc.set_prior(f1.pose)
        r = loc.localize(f.load_image(), f.K)
        assert not r.ok and r.cells_tried == (near[1],) and r.cells_loading == ("c001",)
        assert r.chosen_by == "prior"
    finally:
        loc.close()


def test_a_cells_heads_run_only_with_cell_heads(tiny_site, queries):
    """A cell whose memory finds no pose (an image of another room) answers from its memory
    alone unless cell_heads is set."""
    f0, f2 = queries[0][0], queries[2][0]
    timings = {}
    for heads in (False, True):
        loc = _loc(tiny_site, cells_per_frame=1, cell_heads=heads)
        loc.set_prior(f0.pose)  # room 0's cell, an image of room 2
        r = loc.localize(f2.load_image(), f2.K)
        assert not r.ok and r.cells_tried == ("c000",)
        timings[heads] = r.timings
        loc.set_prior(f2.pose)
        own = loc.localize(f2.load_image(), f2.K)  # its own cell: the memory's pose
        assert own.ok and own.cell == "c002" and own.timings["head_ms"] == 0.0
    assert timings[False]["head_ms"] == 0.0 and timings[True]["head_ms"] > 0.0
    assert _loc(tiny_site).cell_heads is SiteOptions().cell_heads is False


def test_a_warm_start_loads_the_first_cells_before_any_query(tiny_site, queries):
    loc = _loc(tiny_site, max_loaded_cells=2, background=True, warm_start=True)
    try:
        deadline = time.monotonic() + 30
        while loc.counters().loads_pending:
            assert time.monotonic() < deadline
            time.sleep(0.01)
        c = loc.counters()
        assert c.loads == 2 and c.loaded == ("c000", "c001") and c.by_prior == c.by_retrieval == 0
        f = queries[1][0]
        r = loc.localize(f.load_image(), f.K)  # nothing to wait for: its cell is there
        assert r.ok and r.cell == "c001" and r.cells_loading == ()
    finally:
        loc.close()
    cold = _loc(tiny_site, max_loaded_cells=2, background=True)
    time.sleep(0.3)
    assert cold.counters().loads == 0 and cold.counters().loads_pending == ()
    cold.close()


def test_a_broken_cell_map_is_set_aside_and_the_other_cells_go_on(tiny_site, queries, tmp_path):
    site = tmp_path / "site"
    shutil.copytree(tiny_site.site, site)
    (site / "cells" / "c001.acesel").write_bytes(b"not a map at all" * 8)
    loc = SiteLocalizer(site, device="cpu", cells_per_query=1)
    f = queries[1][0]
    r = loc.localize(f.load_image(), f.K)
    assert not r.ok and r.cells_tried == ("c001",)
    assert list(loc.broken) == ["c001"]
    want = f"{site / 'site.json'}: cell c001: map cells/c001.acesel: "
    assert loc.broken["c001"].startswith(want)
    values = dict(loc.diagnostic_values())
    assert values["cells_broken"] == "1" and "c001" in values["last_cell_error"]
    # not tried again: retrieval goes to the room's nearest look-alike among the others, whose
    # map gives no confident pose for an image of another room
    r = loc.localize(f.load_image(), f.K)
    assert r.cells_tried == (_best_cell_by_appearance(loc, f, ["c000", "c002"]),), r.cells_tried
    assert not r.ok and r.pose is None, (r.cell, r.inliers)
    assert list(loc.broken) == ["c001"] and loc.counters().loads == 1
    # the other rooms' images: each in the cell whose region holds the true camera, accurately
    for room in (2, 0):
        g = queries[room][0]
        r = loc.localize(g.load_image(), g.K)
        want = _cell_holding(site, g.pose[:3, 3], loc.margin)
        assert want == tiny_site.cells[room] and r.cells_tried == (want,)
        assert r.ok and r.cell == want, (g.name, r.cell, r.inliers)
        rot_deg, trans_m = pose_error(r.pose, g.pose)
        assert trans_m < 0.1 and rot_deg < 2.0, (g.name, rot_deg, trans_m)
    assert values["site_cells"] == "3"
    assert loc.loaded_cells() == ("c002", "c000")
    assert loc.counters().loads == 2  # the broken one never counts


def test_bad_sites_and_bad_queries_are_refused_in_one_line(tiny_site, tmp_path):
    other = tmp_path / "other.safetensors"
    save_encoder(FastEncoder(), other)
    with pytest.raises(InputError, match=r"site.json: the site was mapped with encoder \w+, "
                                         r"but the encoder loaded is"):
        SiteLocalizer(tiny_site.site, encoder_path=other, device="cpu")
    site = tmp_path / "site"
    shutil.copytree(tiny_site.site, site)
    manifest = json.loads((site / "site.json").read_text())
    for c in manifest["cells"]:
        c["status"] = "failed" if c["status"] == "done" else c["status"]
    (site / "site.json").write_text(json.dumps(manifest))
    with pytest.raises(InputError, match="no cell is done"):
        SiteLocalizer(site, device="cpu")
    (site / "retrieval.safetensors").write_bytes(b"\x00" * 20)
    manifest["cells"][0]["status"] = "done"
    (site / "site.json").write_text(json.dumps(manifest))
    with pytest.raises(InputError, match=f"retrieval file {site / 'retrieval.safetensors'}: "):
        SiteLocalizer(site, device="cpu")
    loc = SiteLocalizer(tiny_site.site, device="cpu")
    with pytest.raises(InputError, match="K: invalid intrinsics"):
        loc.localize(np.zeros((240, 320), np.uint8), np.zeros((3, 3)))
    assert loc.counters().loads == 0  # refused before any cell loads


def test_a_localizer_from_a_checked_map_with_a_shared_encoder_is_the_localizer(tiny_site,
                                                                               queries):
    """core/localizer.py: from_checked + localize_features give what the file constructor and
    localize give; a map of another encoder is refused."""
    path = tiny_site.site / "cells" / "c000.acesel"
    plain = core_localizer.Localizer(path, device="cpu")
    enc, sha = load_encoder(None, "cpu")
    shared = core_localizer.Localizer.from_checked(check_map(path), enc, sha, "cpu")
    assert shared.encoder is enc
    f = queries[0][2]
    a, b = plain.localize(f.load_image(), f.K), shared.localize(f.load_image(), f.K)
    assert a.ok and b.ok and a.inliers == b.inliers and a.head == b.head
    np.testing.assert_allclose(a.pose, b.pose)
    grey, Ks = core_localizer.query_image(f.load_image(), f.K, shared.image_height)
    c = shared.localize_features(shared.encode(grey), Ks)
    np.testing.assert_allclose(c.pose, a.pose)
    assert c.timings["encoder_ms"] == 0.0 and a.timings["encoder_ms"] > 0
    with pytest.raises(InputError, match="made with encoder"):
        core_localizer.Localizer.from_checked(check_map(path), enc, "0" * 64, "cpu")
    assert site_localizer.prior_position(np.eye(4)).tolist() == [0.0, 0.0, 0.0]


def test_the_commands_take_a_site_folder(tiny_site, tmp_path):
    """acesel-localize and acesel-evaluate --map SITE: every room's queries localize in its own
    cell; a broken site is exit status 2 with one line."""
    from mapped_scene import run_cli

    truth = {f.name: f.pose for f in read_ace_folder(tiny_site.scene, "test")}

    def localized_in_their_rooms(csv_path) -> list[str]:
        """The CSV's rows are every query in order; each pose lies in the region of the cell of
        its room, near the true camera. Returns, per pose, that cell."""
        rows = list(csv.DictReader(csv_path.open()))
        assert [row["name"] for row in rows] == list(truth)
        cells = []
        for row in rows:
            if row["ok"] != "1":
                assert row["tx"] == "", row
                continue
            t = np.array([float(row[k]) for k in ("tx", "ty", "tz")])
            cell = tiny_site.cells[tiny_site.room_of(row["name"])]
            assert _cell_holding(tiny_site.site, t, margin=1.0) == cell, row
            assert np.linalg.norm(t - truth[row["name"]][:3, 3]) < 0.1, row
            cells.append(cell)
        assert len(cells) >= 16, rows
        return cells

    def site_line(cells) -> str:
        per_cell = Counter(cells)
        counts = ", ".join(f"{c} {per_cell[c]}" for c in tiny_site.cells if per_cell[c])
        return f"site: poses per cell: {counts}; 3 cell loads, 0 evictions"  # no cell evicted

    out = tmp_path / "poses.csv"
    r = run_cli("localize", tiny_site.scene, "--map", tiny_site.site, "--output", out,
                "--device", "cpu", "--quiet", timeout=600)
    assert r.returncode == 0, r.stderr
    cells = localized_in_their_rooms(out)
    lines = r.stdout.splitlines()
    assert len(lines) == 2 and lines[0].startswith(f"localized {len(cells)}/18 images, "), lines
    assert lines[1] == site_line(cells), lines
    r = run_cli("evaluate", tiny_site.scene, "--map", tiny_site.site, "--device", "cpu",
                "--output", tmp_path / "eval.csv", "--quiet", timeout=600)
    assert r.returncode == 0, r.stderr
    cells = localized_in_their_rooms(tmp_path / "eval.csv")
    lines = r.stdout.splitlines()
    assert f"| frames localized | {len(cells)}/18 |" in lines, r.stdout
    assert [ln for ln in lines if ln.startswith("site:")] == [site_line(cells)], r.stdout
    scored = [row for row in csv.DictReader((tmp_path / "eval.csv").open()) if row["ok"] == "1"]
    for row in scored:  # each error is that of the pose written beside it
        t = np.array([float(row[k]) for k in ("tx", "ty", "tz")])
        err = 100 * np.linalg.norm(t - truth[row["name"]][:3, 3])
        assert float(row["trans_err_cm"]) == pytest.approx(err, abs=0.01), row
    assert np.median([float(row["trans_err_cm"]) for row in scored]) < 10.0
    bad = tmp_path / "bad"
    shutil.copytree(tiny_site.site, bad)
    (bad / "site.json").write_text('{"format": "acesel-site", "format_version": 9}')
    r = run_cli("localize", tiny_site.scene, "--map", bad, "--output", out, "--quiet")
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode == 2 and len(lines) == 1 and "format_version" in lines[0], r.stderr
