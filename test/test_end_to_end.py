"""End to end through the commands (docs/reference.md, "Commands"): the suite's tiny scene,
mapped once by `acesel-map` with the shipped encoder (fixture `mapped_scene`), then `acesel-localize` and `acesel-evaluate` its queries,
and check the files, exit codes and accuracy. The accuracy bound is one a broken loss, solver
or pose convention would miss: a wrong convention puts cameras metres away, a broken loss gives
no inliers."""
import csv
import math

import numpy as np
import pytest

from acesel_ros.core.geometry import pose_error, quat_to_rotmat
from acesel_ros.data.ace_layout import read_ace_folder
from acesel_lab.scenes.synthetic import generate_scene
from mapped_scene import run_cli as cli
from tiny_config import TINY_FLAGS

SHARED_MAP = pytest.mark.xdist_group("mapped_scene")  # one worker runs the shared map's users

COLUMNS = "name,ok,qw,qx,qy,qz,tx,ty,tz,inliers,time_ms".split(",")


@SHARED_MAP
def test_map_writes_map_and_plots(mapped_scene):
    m = mapped_scene
    assert m.map_path.stat().st_size > 10_000
    assert (m.root / "scene_plots" / "training_curve.png").is_file()
    assert (m.root / "scene_plots" / "sampling_overlay.png").is_file()
    assert "map:" in m.map_stdout


@SHARED_MAP
def test_localize_csv_and_accuracy(mapped_scene, tmp_path):
    scene = mapped_scene.scene
    out = tmp_path / "poses.csv"
    r = cli("localize", "--map", mapped_scene.map_path, scene, "--output", out, "--quiet")
    assert r.returncode == 0, r.stderr
    rows = list(csv.reader(open(out)))
    assert rows[0] == COLUMNS
    truth = {f.name: f.pose for f in read_ace_folder(scene, "test")}
    assert [row[0] for row in rows[1:]] == sorted(truth)
    errs = []
    for row in rows[1:]:
        if row[1] == "0":
            assert row[2:9] == [""] * 7
            errs.append((math.inf, math.inf))
            continue
        q = np.array([float(v) for v in row[2:6]])
        assert abs(np.linalg.norm(q) - 1) < 1e-6 and q[0] >= 0
        T = np.eye(4)
        T[:3, :3] = quat_to_rotmat(q)
        T[:3, 3] = [float(v) for v in row[6:9]]
        errs.append(pose_error(T, truth[row[0]]))
        assert int(row[9]) >= 0 and float(row[10]) > 0
    rot = np.median([e[0] for e in errs])
    trans = np.median([e[1] for e in errs])
    ok = sum(np.isfinite(e[1]) for e in errs)
    print(f"\ne2e: {ok}/{len(errs)} localized, median {trans * 100:.1f} cm / {rot:.2f} deg")
    assert trans < 0.25 and rot < 5.0, f"median errors {trans:.3f} m, {rot:.2f} deg"


@SHARED_MAP
def test_evaluate_table_csv_and_plot(mapped_scene, tmp_path):
    root = tmp_path
    r = cli("evaluate", "--map", mapped_scene.map_path, mapped_scene.scene, "--output",
            root / "eval.csv", "--quiet")
    assert r.returncode == 0, r.stderr
    assert "median translation error" in r.stdout and "within 10 cm / 10 deg" in r.stdout
    head = open(root / "eval.csv").readline().strip().split(",")
    assert head == COLUMNS + ["rot_err_deg", "trans_err_cm"]
    assert (root / "eval.png").is_file()


@SHARED_MAP
def test_bad_inputs_exit_2_with_one_line(mapped_scene, tmp_path):
    scene = mapped_scene.scene
    r = cli("map", tmp_path / "nowhere", "--output", tmp_path / "m.acesel")
    assert r.returncode == 2 and "nowhere" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "m.acesel").exists()
    bad = tmp_path / "bad.acesel"
    bad.write_bytes(b"not a map at all")
    r = cli("localize", "--map", bad, scene, "--output", tmp_path / "p.csv")
    assert r.returncode == 2 and "bad.acesel" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "p.csv").exists()
    r = cli("map", scene, "--output", tmp_path / "m.acesel", "--preset", "nope")
    assert r.returncode == 2


def test_map_set_overrides_the_preset(tmp_path, capsys):
    """`acesel-map --set FIELD=VALUE` changes the preset's field; the map records it and the
    iterations actually trained. A field that is not one is a one-line error and no map."""
    from acesel_ros.cli.map import main as map_main
    from acesel_ros.core import mapfile

    scene = generate_scene(tmp_path / "s", seed=4, n_train=6, n_test=1, height=120)
    out = tmp_path / "m.acesel"
    r = cli("map", scene, "--output", out, *TINY_FLAGS, "--quiet", "--no-depth",
            "--set", "buffer_size=6000", "--set", "max_iterations=7", "--set", "head_width=64")
    assert r.returncode == 0, r.stderr
    assert "7 head iterations" in r.stdout
    _, meta = mapfile.load_map(out)
    assert meta["head_width"] == 64 and meta["config"]["buffer_size"] == 6000
    assert meta["config"]["use_depth"] is False and meta["summary"]["heads"][0]["iterations"] == 7
    bad = tmp_path / "bad.acesel"
    for item in ("colour=red", "use_depth=true", "head_width"):  # in-process: the same main()
        assert map_main([str(scene), "--output", str(bad), *TINY_FLAGS, "--set", item]) == 2
        err = capsys.readouterr().err
        assert f"--set '{item}'" in err and len(err.strip().splitlines()) == 1, err
        assert not bad.exists()


def _skewed_copy(scene, out, split, n=None):
    """`scene/split` (its first n frames) rewritten with each K as a decomposed projection
    matrix leaves it: six decimals and a 0.000190 px skew."""
    from acesel_ros.core.frames import Frame
    from acesel_ros.data.ace_layout import write_ace_folder
    frames = read_ace_folder(scene, split)[:n]
    folder = write_ace_folder([Frame(f.name, f.K, f.pose, f.load_image) for f in frames],
                              out, split)
    for f in frames:
        K = np.array(f.K, dtype=np.float64)
        K[0, 1] = 0.000190
        (folder / "calibration" / f"{f.name}.txt").write_text(
            "".join(" ".join(f"{v:.6f}" for v in row) + "\n" for row in K))
    return folder


@SHARED_MAP
def test_a_sub_pixel_skew_maps_and_localizes_as_without_it(mapped_scene, tmp_path):
    scene = mapped_scene.scene
    skewed = tmp_path / "skewed"
    _skewed_copy(scene, skewed, "train", 12)
    test_folder = _skewed_copy(scene, skewed, "test")
    r = cli("map", skewed, "--output", tmp_path / "skewed.acesel", *TINY_FLAGS,
            "--set", "max_iterations=100", "--quiet")
    assert r.returncode == 0, r.stderr
    plain, bent = tmp_path / "plain.csv", tmp_path / "bent.csv"
    for folder, out in ((scene / "test", plain), (test_folder, bent)):
        r = cli("localize", "--map", mapped_scene.map_path, folder, "--output", out, "--quiet")
        assert r.returncode == 0, r.stderr
    a, b = list(csv.reader(open(plain))), list(csv.reader(open(bent)))
    assert sum(row[1] == "1" for row in a[1:]) >= 6
    for ra, rb in zip(a[1:], b[1:]):  # K written with six decimals: the same poses to 1e-4
        assert ra[:2] == rb[:2]
        if ra[1] == "1":
            assert np.allclose([float(v) for v in ra[2:9]], [float(v) for v in rb[2:9]],
                               atol=1e-3), (ra, rb)
