"""acesel-align: map_alignment from poses known in both frames (two POSES.csv-style tables
matched by name, or one table with both)."""
from __future__ import annotations

import math

import numpy as np
import pytest
import yaml

from acesel_ros.cli import align
from acesel_ros.cli.localize import poses_csv
from acesel_ros.core.alignment import Similarity
from acesel_ros.core.geometry import make_pose, quat_to_rotmat, rotmat_to_quat
from acesel_ros.ros.node_config import parse_config

SIM = Similarity(quat_to_rotmat([0.9, 0.1, 0.2, -0.3]), np.array([4.0, -2.0, 0.25]), 0.5)


def camera_poses(n=8, seed=0):
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        q = rng.normal(size=4)
        out.append(make_pose(quat_to_rotmat(q), rng.uniform(-3, 3, size=3)))
    return out


def rows(poses, prefix="img"):
    return [{"name": f"{prefix}{i:03d}", "ok": True, "pose": T, "inliers": 500,
             "time_ms": 10.0} for i, T in enumerate(poses)]


def test_two_poses_csv_files_give_the_similarity_and_a_params_file(tmp_path, capsys):
    poses = camera_poses()
    mapped = [SIM.apply_pose(T) for T in poses]
    a, m = tmp_path / "acesel.csv", tmp_path / "map.csv"
    ra = rows(poses)
    ra.append({"name": "lost", "ok": False, "pose": None, "inliers": 3, "time_ms": 1.0})
    a.write_text(poses_csv(ra))
    m.write_text(poses_csv(list(reversed(rows(mapped)))))  # order does not matter: by name
    out = tmp_path / "params.yaml"
    assert align.main([str(a), str(m), "--output", str(out)]) == 0
    text = capsys.readouterr().out
    assert "8 positions; similarity: scale 0.5," in text
    assert "orientation check (deg): median 0.000, max 0.000" in text
    params = yaml.safe_load(out.read_text())["localizer"]["ros__parameters"]
    assert params["map_alignment_scale"] == pytest.approx(0.5, abs=1e-8)
    np.testing.assert_allclose(params["map_alignment"][:3], SIM.translation, atol=1e-7)
    np.testing.assert_allclose(params["map_alignment"][3:], rotmat_to_quat(SIM.rotation),
                               atol=1e-8)
    # what the node makes of it maps the acesel poses onto the map poses
    cfg = parse_config({"map_path": "m", **params})
    for T, want in zip(poses, mapped):
        np.testing.assert_allclose(cfg.alignment.apply_pose(T), want, atol=1e-6)


def test_one_csv_with_both_and_a_rigid_fit(tmp_path, capsys):
    pts = np.random.default_rng(4).uniform(-5, 5, size=(6, 3))
    rigid = Similarity(quat_to_rotmat([math.cos(0.3), 0, 0, math.sin(0.3)]),
                       np.array([1.0, 2.0, 0.0]), 1.0)
    dst = rigid.apply_points(pts)
    lines = ["name,acesel_tx,acesel_ty,acesel_tz,map_tx,map_ty,map_tz"]
    lines += [f"p{i}," + ",".join(repr(float(v)) for v in (*a, *b))
              for i, (a, b) in enumerate(zip(pts, dst))]
    both = tmp_path / "both.csv"
    both.write_text("\n".join(lines) + "\n")
    assert align.main([str(both), "--no-scale"]) == 0
    text = capsys.readouterr().out
    assert "6 positions; rigid (scale fixed at 1): scale 1, rotation 34.377 deg" in text
    assert "rms 0.0000" in text and "map_alignment_scale: 1\n" in text
    assert "orientation check" not in text  # no quaternions given


@pytest.mark.parametrize("content,reason", [
    ("name,tx,ty\nA,1,2\n", "missing column(s) tz"),
    ("name,tx,ty,tz\nA,1,2,x\n", ":2: columns tx, ty, tz must be numbers"),
    ("name,tx,ty,tz\nA,1,2,3\nB,1,2,4\n", "only 2 image(s) have a position in both frames"),
    ("name,tx,ty,tz\nA,0,0,0\nB,1,1,1\nC,2,2,2\n", "degenerate"),
])
def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys, content, reason):
    f = tmp_path / "a.csv"
    f.write_text(content)
    assert align.main([str(f), str(f)]) == 2
    err = capsys.readouterr().err.strip()
    assert reason in err and "\n" not in err and err.startswith("acesel-align: error: ")
