"""The `building` scene family (acesel_lab.scenes.building): six rooms either side of a corridor,
open doors, every camera in the free space, a mapping walk through every room, queries near it
in every room, per-frame room labels, valid depth, rooms that look different."""
from __future__ import annotations

import json

import numpy as np
import pytest

from acesel_ros.core.geometry import is_rigid
from acesel_ros.data.ace_layout import read_ace_folder
from acesel_lab.scenes.building import frame_rooms
from acesel_lab.scenes.cache import ensure_scene
from acesel_lab.scenes.families import FAMILIES, build_family, render_view
from acesel_lab.scenes.synthetic import look_pose

SPACES = [f"room_{k}" for k in range(6)] + ["corridor"]


@pytest.fixture(scope="module")
def scene():
    """The default frame counts (no image is rendered by build_family)."""
    return build_family("building", seed=0, height=24)


def _arrays(quads):
    return (np.stack([q.origin for q in quads]), np.stack([q.u for q in quads]),
            np.stack([q.v for q in quads]))


def _rays(quads, origin, dirs):
    """Distance along each unit direction (N x 3) from origin to the first quad; inf if none."""
    o, u, v = _arrays(quads)
    n = np.cross(u, v)
    with np.errstate(divide="ignore", invalid="ignore"):  # rays parallel to a quad
        t = np.einsum("qk,qk->q", o - origin, n)[None] / (dirs @ n.T)  # N x Q
        p = origin + dirs[:, None, :] * t[..., None] - o[None]
        a = np.einsum("nqk,qk->nq", p, u) / np.einsum("qk,qk->q", u, u)
        b = np.einsum("nqk,qk->nq", p, v) / np.einsum("qk,qk->q", v, v)
        hit = (t > 1e-6) & (a >= 0) & (a <= 1) & (b >= 0) & (b <= 1)
    return np.where(hit, t, np.inf).min(1)


def _nearest_surface(quads, p):
    """Exact distance from a point to the nearest rectangle."""
    o, u, v = _arrays(quads)
    r = p - o
    a = np.clip(np.einsum("qk,qk->q", r, u) / np.einsum("qk,qk->q", u, u), 0, 1)
    b = np.clip(np.einsum("qk,qk->q", r, v) / np.einsum("qk,qk->q", v, v), 0, 1)
    return float(np.linalg.norm(r - a[:, None] * u - b[:, None] * v, axis=1).min())


def _rect_of(scene, name):
    s = next(s for s in scene.info["building"]["spaces"] if s["name"] == name)
    return np.array(s["lo"]), np.array(s["hi"])


def _in(lo, hi, xy, tol=0.0):
    return bool(np.all(xy >= np.asarray(lo) - tol) and np.all(xy <= np.asarray(hi) + tol))


def test_registered_with_default_counts():
    fam = FAMILIES["building"]
    assert (fam.n_train, fam.n_test) == (300, 60)


def test_plan_six_rooms_off_a_corridor_with_open_doors(scene):
    b = scene.info["building"]
    assert [s["name"] for s in b["spaces"]] == SPACES
    rects = {s["name"]: (np.array(s["lo"]), np.array(s["hi"])) for s in b["spaces"]}
    for name in SPACES[:6]:
        lo, hi = rects[name]
        assert np.all((hi - lo >= 3.5) & (hi - lo <= 4.7)), name  # about 4 x 4 m
    for i, a in enumerate(SPACES):  # the spaces are apart by at least a wall
        for c in SPACES[i + 1:]:
            (l1, h1), (l2, h2) = rects[a], rects[c]
            assert np.any((l1 > h2 + 0.1) | (l2 > h1 + 0.1)), (a, c)
    assert sorted(d["room"] for d in b["doors"]) == SPACES[:6]
    assert 2.5 <= b["ceiling_m"] <= 2.8
    z = 1.0
    for d in b["doors"]:
        lo, hi = np.array(d["lo"]), np.array(d["hi"])
        assert 0.9 <= hi[0] - lo[0] <= 1.1 and d["height_m"] >= 2.0
        cx = (lo[0] + hi[0]) / 2
        rlo, rhi = rects[d["room"]]
        into_room = 1.0 if rhi[1] < lo[1] + 1e-6 else -1.0  # +1: the room lies towards -y
        # the door is open: from 0.5 m inside the corridor straight into the room
        start = np.array([cx, (hi[1] if into_room > 0 else lo[1]) + 0.5 * into_room, z])
        t = _rays(scene.quads, start, np.array([[0.0, -into_room, 0.0]]))[0]
        far = 0.5 + (hi[1] - lo[1]) + (rhi[1] - rlo[1])  # the room's far wall
        assert far - 0.6 < t <= far + 1e-3, (d, t, far)  # through the doorway (a box may stand there)
        # ... and the wall beside it is closed
        beside = start + [0.9 if cx + 1.0 < rhi[0] else -0.9, 0, 0]
        assert abs(_rays(scene.quads, beside, np.array([[0.0, -into_room, 0.0]]))[0] - 0.5) < 0.02


def test_every_camera_inside_the_building_away_from_walls(scene):
    dirs = np.array([[np.cos(a), np.sin(a), 0.0] for a in np.linspace(0, 2 * np.pi, 36, endpoint=False)]
                    + [[0, 0, -1.0], [0, 0, 1.0]])
    top = scene.info["building"]["ceiling_m"]
    for kind, poses, clear in (("map", scene.train, 0.2), ("query", scene.test, 0.35)):
        for i, T in enumerate(poses):
            c = T[:3, 3]
            assert is_rigid(T, tol=1e-6)
            assert 1.2 <= c[2] <= 1.6, (kind, i, c)
            assert _nearest_surface(scene.quads, c) >= clear, (kind, i, c)
            # closed all round (not outside, not between a wall's two faces), floor below, ceiling above
            *t, down, up = _rays(scene.quads, c, dirs)
            assert np.all(np.isfinite(t) & (np.array(t) < 20.0)), (kind, i, c)
            assert abs(down - c[2]) < 1e-3, (kind, i, c)
            assert 2.0 - 1e-3 <= c[2] + up <= top + 1e-3, (kind, i, c)  # the ceiling, or a lintel in a doorway


def test_labels_rooms_and_the_walk_through_every_room(scene):
    rooms = scene.info["frame_rooms"]
    assert list(rooms) == [f"map_{i:04d}" for i in range(300)] + [f"query_{i:04d}" for i in range(60)]
    doors = {d["room"]: d for d in scene.info["building"]["doors"]}
    for kind, poses in (("map", scene.train), ("query", scene.test)):
        for i, T in enumerate(poses):
            name = rooms[f"{kind}_{i:04d}"]
            xy = T[:2, 3]
            in_door = name in doors and _in(doors[name]["lo"], doors[name]["hi"], xy)
            assert _in(*_rect_of(scene, name), xy) or in_door, (kind, i, name, xy)
    train = [rooms[f"map_{i:04d}"] for i in range(300)]
    test = [rooms[f"query_{i:04d}"] for i in range(60)]
    for name in SPACES:
        assert train.count(name) >= 25 and test.count(name) >= 60 // 7, name
    # one walk: each room entered once, from the corridor, its frames in one run
    runs = [r for k, r in enumerate(train) if k == 0 or r != train[k - 1]]
    assert sorted(r for r in runs if r != "corridor") == SPACES[:6]
    assert runs[::2] == ["corridor"] * 7 and len(runs) == 13
    # looking around: in every room the mapping frames face every direction (8 sectors of 45 deg)
    for name in SPACES[:6]:
        yaw = [np.arctan2(T[1, 2], T[0, 2]) for T, r in zip(scene.train, train) if r == name]
        assert len(np.unique(np.floor((np.array(yaw) + np.pi) / (np.pi / 4)))) == 8, name


def test_queries_near_but_off_the_walk(scene):
    walk = np.stack([T[:3, 3] for T in scene.train])
    for i, T in enumerate(scene.test):
        d = np.linalg.norm(walk[:, :2] - T[:2, 3], axis=1)
        assert 0.08 <= d.min() <= 0.8, (i, d.min())
        j = int(np.argmin(d))
        turn = np.degrees(np.arccos(np.clip(T[:3, 2] @ scene.train[j][:3, 2], -1, 1)))
        assert d.min() > 0.15 or turn > 3.0, (i, d.min(), turn)


def test_deterministic_for_a_seed_and_another_seed_another_building(scene):
    again = build_family("building", seed=0, height=24)
    assert again.info == scene.info
    np.testing.assert_array_equal(np.stack(again.train), np.stack(scene.train))
    np.testing.assert_array_equal(np.stack(again.test), np.stack(scene.test))
    assert len(again.quads) == len(scene.quads)
    for a, b in zip(again.quads, scene.quads):
        np.testing.assert_array_equal(a.origin, b.origin)
        np.testing.assert_array_equal(a.texture, b.texture)
        np.testing.assert_array_equal(a.detail, b.detail)
        assert (a.albedo, a.tile) == (b.albedo, b.tile)
    other = build_family("building", seed=1, height=24)
    assert other.info["building"] != scene.info["building"]


def test_depth_valid_and_rooms_look_different(scene):
    h, w = 24, 32
    K = scene.K
    rooms = scene.info["frame_rooms"]
    for name in SPACES:  # two mapping frames of every space: a surface on (almost) every pixel
        idx = [i for i in range(len(scene.train)) if rooms[f"map_{i:04d}"] == name]
        for i in (idx[len(idx) // 3], idx[2 * len(idx) // 3]):
            _, depth = render_view(scene.quads, scene.train[i], K, h, w)
            assert (depth > 0).mean() >= 0.99 and depth[depth > 0].min() > 0.15, (name, i)
    # the same four views (from the middle, towards each wall) differ from room to room
    views = {}
    for name in SPACES[:6]:
        lo, hi = _rect_of(scene, name)
        c = np.r_[(lo + hi) / 2, 1.4]
        views[name] = np.stack([render_view(scene.quads, look_pose(c, a), K, h, w)[0].astype(float)
                                for a in (0, np.pi / 2, np.pi, -np.pi / 2)])
    for i, a in enumerate(SPACES[:6]):
        for b in SPACES[i + 1:6]:
            assert np.abs(views[a] - views[b]).mean() > 8, (a, b)


def test_every_room_has_plain_and_textured_walls(scene):
    """Wall pieces lie in the rooms' face planes: 1 or 2 of each room's 4 walls are plain."""
    for name in SPACES[:6]:
        lo, hi = _rect_of(scene, name)
        faces = [(1, lo[1]), (1, hi[1]), (0, lo[0]), (0, hi[0])]
        plain = 0
        for axis, at in faces:
            pieces = [q for q in scene.quads
                      if abs(q.normal[axis]) > 0.99 and abs(q.origin[axis] - at) < 1e-3
                      and _in(lo, hi, (q.origin + (q.u + q.v) / 2)[:2], tol=0.01)]
            assert pieces, (name, axis, at)
            kinds = {q.texture is None for q in pieces}
            assert len(kinds) == 1, (name, axis, at)  # the pieces of a wall look alike
            plain += kinds.pop()
        assert 1 <= plain <= 2, name


def test_ensure_scene_writes_the_rooms_of_the_frames(tmp_path):
    path = ensure_scene(tmp_path, "building", 0, 8, 7, 16)
    meta = json.loads((path / "scene.json").read_text())
    assert (meta["family"], meta["n_train"], meta["n_test"], meta["height"]) == ("building", 8, 7, 16)
    rooms = frame_rooms(path)
    names = [f.name for f in read_ace_folder(path, "train")] + [f.name for f in read_ace_folder(path, "test")]
    assert sorted(rooms) == sorted(names)
    assert sorted(rooms[n] for n in names if n.startswith("query_")) == sorted(SPACES)  # one query each
    for f in read_ace_folder(path, "train"):
        assert (f.load_depth() > 0).mean() >= 0.99
    stamp = (path / "scene.json").stat().st_mtime_ns
    assert ensure_scene(tmp_path, "building", 0, 8, 7, 16) == path
    assert (path / "scene.json").stat().st_mtime_ns == stamp  # reused


def test_building_views_writes_plan_and_sheet(tmp_path):
    from acesel_lab.diagnostics.building_views import main

    assert main(["--out", str(tmp_path), "--train", "14", "--test", "7", "--height", "16",
                 "--per-room", "1"]) == 0
    for png in ("building_plan.png", "building_sheet.png"):
        assert (tmp_path / png).stat().st_size > 1000
