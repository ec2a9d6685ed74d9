"""Scene families for the sampling ablation (acesel_lab.scenes.families): determinism, ACE layout,
rigid poses, depth against an independent ray cast of the known geometry, and what each
family is for (plain walls, sky, a large extent, lighting change and occluders)."""
from __future__ import annotations

import numpy as np
import pytest

from acesel_ros.core.errors import InputError
from acesel_ros.core.geometry import is_rigid
from acesel_ros.data.ace_layout import read_ace_folder
from acesel_lab.scenes.families import (FAMILIES, build_family, generate_family, query_conditions,
                                        render_family, render_view)

H = 36  # tiny images: 36 x 48
SMALL = dict(n_train=4, n_test=3, height=H)


@pytest.fixture(scope="module")
def scenes(tmp_path_factory):
    """Each family generated twice from seed 3 and once from seed 4."""
    root = tmp_path_factory.mktemp("scenes")
    out = {}
    for name in FAMILIES:
        a = generate_family(name, root / f"{name}_a", seed=3, **SMALL)
        b = generate_family(name, root / f"{name}_b", seed=3, **SMALL)
        c = generate_family(name, root / f"{name}_c", seed=4, **SMALL)
        out[name] = (a, b, c)
    return out


def _load(folder, split):
    frames = read_ace_folder(folder, split)
    return frames, [f.load_image() for f in frames], [f.load_depth() for f in frames]


def _cast(quads, pose, K, pix):
    """Independent ray cast of pixel centres (N x 2): (camera-z depth, index of the quad hit; -1 none)."""
    rays = np.c_[pix, np.ones(len(pix))] @ np.linalg.inv(K).T @ pose[:3, :3].T
    c = pose[:3, 3]
    best = np.full(len(pix), np.inf)
    which = np.full(len(pix), -1)
    for j, q in enumerate(quads):
        n = np.cross(q.u, q.v)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = ((q.origin - c) @ n) / (rays @ n)
        p = c + rays * t[:, None] - q.origin
        a = p @ q.u / (q.u @ q.u)
        b = p @ q.v / (q.v @ q.v)
        hit = (t > 1e-3) & (t < best) & (a >= 0) & (a <= 1) & (b >= 0) & (b <= 1)
        best[hit], which[hit] = t[hit], j
    return np.where(np.isfinite(best), best, 0.0), which


def _pixels(h, w):
    ys, xs = np.mgrid[0:h, 0:w]
    return np.c_[xs.ravel(), ys.ravel()].astype(float)


def _on_static(quads, pts, tol=2e-3):
    """Boolean per 3-D point: lies on one of the quads (within tol metres)."""
    on = np.zeros(len(pts), bool)
    for q in quads:
        n = np.cross(q.u, q.v)
        n = n / np.linalg.norm(n)
        p = pts - q.origin
        a = p @ q.u / (q.u @ q.u)
        b = p @ q.v / (q.v @ q.v)
        on |= (np.abs(p @ n) < tol) & (a > -1e-3) & (a < 1 + 1e-3) & (b > -1e-3) & (b < 1 + 1e-3)
    return on


def _backproject(depth, K, pose):
    h, w = depth.shape
    pix = _pixels(h, w)
    d = depth.ravel().astype(np.float64)
    cam = np.c_[pix, np.ones(len(pix))] @ np.linalg.inv(K).T * d[:, None]
    return cam @ pose[:3, :3].T + pose[:3, 3], d > 0


@pytest.mark.parametrize("name", list(FAMILIES))
def test_deterministic_from_seed(scenes, name):
    a, b, c = scenes[name]
    for split in ("train", "test"):
        fa, ia, da = _load(a, split)
        fb, ib, db = _load(b, split)
        _, ic, _ = _load(c, split)
        assert [f.name for f in fa] == [f.name for f in fb]
        for x, y in zip(ia, ib):
            assert np.array_equal(x, y)
        for x, y in zip(da, db):
            assert np.array_equal(x, y)
        for x, y in zip(fa, fb):
            assert np.array_equal(x.pose, y.pose)
        # another seed is another scene
        assert np.mean([np.mean(np.abs(x.astype(int) - z)) for x, z in zip(ia, ic)]) > 5


@pytest.mark.parametrize("name", list(FAMILIES))
def test_layout_poses_and_depth_match_geometry(scenes, name):
    folder = scenes[name][0]
    scene = build_family(name, seed=3, **SMALL)
    for split, n, extra in (("train", 4, None), ("test", 3, scene.test_occluders)):
        frames, imgs, depths = _load(folder, split)
        assert len(frames) == n
        for i, (f, img, depth) in enumerate(zip(frames, imgs, depths)):
            assert is_rigid(f.pose, tol=1e-6)
            assert img.shape == (H, 48) and depth.shape == (H, 48) and depth.dtype == np.float32
            assert np.allclose(f.K, scene.K)
            quads = scene.quads + (extra[i] if extra else [])
            pix = _pixels(H, 48)[::7]  # a spread of pixels
            t, which = _cast(quads, f.pose, f.K, pix)
            d = depth.ravel()[::7].astype(np.float64)
            assert np.allclose(d, t, rtol=1e-4, atol=1e-4), (name, split, i)
            assert (which >= 0).mean() > 0.5  # most pixels see a surface
            # back-projected depth lies on the plane of the quad the ray hits
            pts, valid = _backproject(depth, f.K, f.pose)
            pts, valid = pts[::7], valid[::7]
            for p, j in zip(pts[valid], which[valid]):
                q = quads[j]
                nrm = np.cross(q.u, q.v) / np.linalg.norm(np.cross(q.u, q.v))
                assert abs((p - q.origin) @ nrm) < 1e-3 * max(1.0, np.linalg.norm(p - f.pose[:3, 3]))


def test_room_plain_is_mostly_plain():
    scene = build_family("room_plain", seed=3, n_train=6, n_test=1, height=H)
    plain = []
    for T in scene.train:
        _, which = _cast(scene.quads, T, scene.K, _pixels(H, 48))
        plain.append(np.mean([scene.quads[j].texture is None for j in which if j >= 0]))
    textured = sum(q.texture is not None for q in scene.quads)
    assert np.mean(plain) > 0.4, plain  # large textureless areas in view
    assert textured >= 10  # ... and textured boxes and posters


def test_facade_has_sky_ground_and_a_far_building_front():
    scene = build_family("facade", seed=3, n_train=5, n_test=2, height=H)
    train, _ = render_family(scene)
    depths = np.stack([f.load_depth() for f in train])
    imgs = np.stack([f.load_image() for f in train])
    sky = depths == 0
    assert 0.01 < sky.mean() < 0.6
    assert np.all(sky[:, -1, :] == 0)  # the bottom row is ground, never sky
    # sky is a smooth gradient: no texture in it
    assert np.abs(np.diff(imgs.astype(int), axis=2)[sky[:, :, 1:] & sky[:, :, :-1]]).max() <= 1
    assert 4.0 < np.median(depths[~sky]) < 25.0
    assert scene.extent_m() > 25


def test_large_spans_the_area_with_test_interleaved(scenes):
    frames, _, _ = _load(scenes["large"][0], "train")
    tests, _, _ = _load(scenes["large"][0], "test")
    tx = np.array([f.pose[0, 3] for f in frames])
    qx = np.array([f.pose[0, 3] for f in tests])
    assert tx.max() - tx.min() >= 60
    # every query lies between two mapping frames, and the queries cover the whole walk
    assert np.all((qx > tx.min()) & (qx < tx.max()))
    assert qx.max() - qx.min() >= 40
    scene = build_family("large", seed=3, **SMALL)
    corners = np.stack([q.origin + s * q.u + r * q.v for q in scene.quads for s in (0, 1) for r in (0, 1)])
    assert np.ptp(corners[:, 0]) >= 90


def test_lighting_change_and_occluders(scenes):
    folder = scenes["lighting_occluders"][0]
    scene = build_family("lighting_occluders", seed=3, **SMALL)
    train, timgs, tdepths = _load(folder, "train")
    test, qimgs, qdepths = _load(folder, "test")
    # mapping frames see only the static geometry
    for f, d in zip(train, tdepths):
        pts, valid = _backproject(d, f.K, f.pose)
        assert _on_static(scene.quads, pts[valid]).all()
    # every query has occluder pixels that are no part of the map geometry
    for f, d in zip(test, qdepths):
        pts, valid = _backproject(d, f.K, f.pose)
        off = ~_on_static(scene.quads, pts[valid])
        assert off.mean() > 0.02, off.mean()
    # query lighting differs: the same query view rendered under mapping lighting is brighter
    for i, (f, img) in enumerate(zip(test, qimgs)):
        ref, _ = render_view(scene.quads + scene.test_occluders[i], f.pose, f.K, H, 48)
        assert img.mean() < 0.9 * ref.mean()
        h1 = np.histogram(img, 16, (0, 256))[0]
        h2 = np.histogram(ref, 16, (0, 256))[0]
        assert np.abs(h1 - h2).sum() > 0.3 * img.size
    assert np.mean(qimgs) < 0.9 * np.mean(timgs)


def test_query_conditions_split_lighting_from_occluders():
    scene = build_family("lighting_occluders", seed=3, **SMALL)
    conds = dict(query_conditions(scene))
    assert list(conds) == ["as benchmarked", "no occluders", "mapping lighting", "neither"]
    assert conds["as benchmarked"] is scene
    assert conds["no occluders"].test_occluders is None
    assert conds["no occluders"].test_lights is scene.test_lights
    assert conds["mapping lighting"].test_lights is None
    assert conds["mapping lighting"].test_occluders is scene.test_occluders
    assert conds["neither"].test_lights is None and conds["neither"].test_occluders is None
    assert [n for n, _ in query_conditions(build_family("room_plain", seed=3, **SMALL))] == ["as benchmarked"]


@pytest.mark.parametrize("name", sorted(FAMILIES))
def test_mapping_frames_do_not_depend_on_the_query_count(name):
    """A map trained on a family's frames can be evaluated on more queries of the same room
    (`acesel_lab.diagnostics.lighting_occluders_split --queries`): room and mapping poses are drawn first."""
    a = build_family(name, seed=3, n_train=4, n_test=3, height=H)
    b = build_family(name, seed=3, n_train=4, n_test=9, height=H)
    assert len(b.test) == 9 and len(a.quads) == len(b.quads)
    for qa, qb in zip(a.quads, b.quads):
        np.testing.assert_array_equal(qa.origin, qb.origin)
        np.testing.assert_array_equal(qa.u, qb.u)
        np.testing.assert_array_equal(qa.texture, qb.texture)
    np.testing.assert_array_equal(np.stack(a.train), np.stack(b.train))
    assert not np.allclose(np.stack(a.test), np.stack(b.test[:3]))  # the queries are new


def test_unknown_family_is_an_input_error(tmp_path):
    with pytest.raises(InputError, match="unknown scene family 'moon'"):
        generate_family("moon", tmp_path, seed=0, **SMALL)
    with pytest.raises(InputError, match="n_train"):
        build_family("facade", n_train=1, n_test=1, height=H)
