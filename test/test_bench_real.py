"""Real captures as acesel-bench families: exported once from ../shared/real through the
product's readers with a fixed holdout, benchmarked like the generated families, and skipped
with the reason where the captures are absent."""
from __future__ import annotations

import csv
import json

from acesel_lab.bench import cli as bench_cli
from acesel_lab.scenes.real import REAL_CAPTURES, ensure_real_scene, missing_reason
from acesel_ros.data.ace_layout import read_ace_folder
from test_capture_readers import REAL, needs_real
from tiny_config import TINY


def test_absent_captures_are_skipped_with_the_reason(tmp_path, capsys):
    none = tmp_path / "no_real"
    assert missing_reason("fox", none) == (f"fox: skipped, {none / 'fox'} not found "
                                           "(real captures: --real-root or $ACESEL_REAL_DATA)")
    rc = bench_cli.main(["--families", "fox,fern", "--real-root", str(none), "--out", str(tmp_path / "b")])
    err = capsys.readouterr().err
    assert rc == 2 and "nothing to run: fox: skipped" in err and "fern: skipped" in err
    assert not (tmp_path / "b" / "scenes").exists()


def test_unknown_family_names_the_real_ones_too(tmp_path, capsys):
    assert bench_cli.main(["--families", "cat", "--out", str(tmp_path)]) == 2
    assert "fox, fern" in capsys.readouterr().err


@needs_real
def test_real_scene_is_the_holdout_split_and_is_reused(tmp_path):
    scene = ensure_real_scene(tmp_path, "fern", REAL)
    train, test = read_ace_folder(scene, "train"), read_ace_folder(scene, "test")
    assert (len(train), len(test)) == (16, 4)  # 20 frames, every 5th held out (index 2 mod 5)
    assert [f.name for f in test] == ["image002", "image007", "image012", "image017"]
    meta = json.loads((scene / "scene.json").read_text())
    assert meta["holdout_every"] == REAL_CAPTURES["fern"].holdout_every == 5
    stamp = (scene / "scene.json").stat().st_mtime_ns
    assert ensure_real_scene(tmp_path, "fern", REAL) == scene
    assert (scene / "scene.json").stat().st_mtime_ns == stamp  # reused, not exported again
    fold0 = ensure_real_scene(tmp_path, "fern", REAL, offset=0)  # a cross-validation fold
    assert fold0 != scene and fold0.name == "fern_every5_at0"
    assert [f.name for f in read_ace_folder(fold0, "test")] == ["image000", "image005", "image010", "image015"]
    assert json.loads((fold0 / "scene.json").read_text())["holdout_offset"] == 0


@needs_real
def test_bench_maps_and_scores_a_real_capture(tmp_path):
    """fern through the families benchmark on the tiny schedule: a row with the capture-unit
    columns, and a rotation error a wrong reader or axis convention would miss (a broken LLFF
    column order gives ~4 deg, OpenGL axes left in ~6.5 deg: test_capture_readers)."""
    out = tmp_path / "bench"
    sets = [a for k, v in {**TINY, "buffer_size": 16000, "max_iterations": 200, "batch_size": 1024,
                           "head_width": 128}.items() for a in ("--set", f"{k}={v}")]
    rc = bench_cli.main(["--families", "fern", "--strategies", "random", "--preset", "cpu", *sets,
                         "--real-root", str(REAL), "--out", str(out), "--quiet", "--device", "cpu"])
    assert rc == 0
    rows = list(csv.DictReader(open(out / "bench.csv")))
    assert len(rows) == 1 and rows[0]["family"] == "fern" and rows[0]["frames_test"] == "4"
    assert float(rows[0]["med_rot_deg"]) < 3.0
    # the spread of the 4 held-out cameras is ~1.5 units: the tiny map's ~0.8 units is ~55 %; a
    # wrong convention is tens of units off (thousands of per cent)
    assert 0.0 < float(rows[0]["med_trans_spread_pct"]) < 100.0
    assert 0.0 <= float(rows[0]["pct_1spread_1deg"]) <= 100.0
    md = (out / "bench.md").read_text()
    assert "median trans (% spread)" in md and "| fern |" in md


def test_a_folds_scene_name_says_its_fold():
    from pathlib import Path

    from acesel_lab.scenes.real import Fold, fold_of, real_scene_dir
    assert fold_of(real_scene_dir(Path("runs"), "fern", 3).name) == Fold("fern", 5, 3)
    assert fold_of(real_scene_dir(Path("runs"), "fern").name) is None
    assert fold_of("room_plain_s0_80x50_h480") is None
