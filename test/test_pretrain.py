"""Encoder pretraining (acesel-pretrain): correspondences between rendered views, the InfoNCE
loss against a hand computation, the Debian texture pool, and the CLI's checkpoint/resume,
--init and --export."""
from __future__ import annotations

import csv
import zipfile

import numpy as np
import pytest
import torch
from PIL import Image

from acesel_lab import pretrain
from acesel_lab.scenes import texture_packages as tp
from acesel_lab.scenes import textures
from acesel_lab.scenes.pairs import correspondences, render_view_set
from acesel_ros.core.encoder import FastEncoder, load_encoder, save_encoder
from acesel_ros.core.mapfile import load_tensors


def _world(K, T, px, depth):
    """Camera-z depth at pixels (N x 2) -> world points (N x 3)."""
    cam = np.c_[px, np.ones(len(px))] @ np.linalg.inv(K).T * depth[:, None]
    return cam @ T[:3, :3].T + T[:3, 3]


def test_correspondences_see_the_same_surface_point():
    scene = render_view_set(seed=5, n_views=6, height=96, width=128, pool="pretrain")
    rng = np.random.default_rng(0)
    K, poses = scene["K"], scene["poses"]
    checked = 0
    for a, b in ((a, b) for a in range(6) for b in range(6) if a != b):
        cells, pix, world = correspondences(scene, a, b, 200, rng, with_world=True)
        if len(cells) < 10:
            continue
        da, db = scene["depths"][a].astype(np.float32), scene["depths"][b].astype(np.float32)
        pa = np.c_[cells[:, 1] * 8 + 4, cells[:, 0] * 8 + 4].astype(float)  # sampled cell pixel
        wa = _world(K, poses[a], pa, da[pa[:, 1].astype(int), pa[:, 0].astype(int)])
        ib = np.round(pix).astype(int)
        wb = _world(K, poses[b], pix.astype(float), db[ib[:, 1], ib[:, 0]])
        assert np.allclose(world, wa, atol=1e-3)  # the returned 3-D points are A's cell points
        err = np.linalg.norm(wa - wb, axis=1)
        # depth of B read at the rounded pixel: a few cm on a slanted wall at most
        assert np.median(err) < 0.03, (a, b, np.median(err))
        # and the point projects where it was said to
        cb = (wa - poses[b][:3, 3]) @ poses[b][:3, :3]
        uv = cb @ K.T
        assert np.allclose(uv[:, :2] / uv[:, 2:], pix, atol=1e-3)
        checked += 1
    assert checked >= 3


def test_pair_loss_equals_hand_computed_infonce():
    torch.manual_seed(0)
    fa = torch.randn(16, 3, 4)
    noise = 1.5 * torch.randn(16, 3, 4)
    fb = fa + noise
    cells = torch.tensor([[0, 0], [1, 2], [2, 3], [0, 1]])
    pix = torch.stack([cells[:, 1] * 8 + 3.5, cells[:, 0] * 8 + 3.5], 1).float()  # exact cell centres
    loss, acc = pretrain.pair_loss(fa, fb, cells, pix, temp=0.5)
    a = fa[:, cells[:, 0], cells[:, 1]].T.numpy().astype(np.float64)
    b = fb[:, cells[:, 0], cells[:, 1]].T.numpy().astype(np.float64)
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    b /= np.linalg.norm(b, axis=1, keepdims=True)
    s = a @ b.T / 0.5

    def ce(m):
        return np.mean(np.log(np.exp(m).sum(1)) - np.diag(m))

    assert loss.item() == pytest.approx(0.5 * (ce(s) + ce(s.T)), rel=1e-5)
    assert loss.item() > 0.3  # not a trivially separable case
    assert acc.item() == pytest.approx(np.mean(s.argmax(1) == np.arange(4)))


def test_soft_target_infonce_equals_hand_computed_and_spares_near_points():
    torch.manual_seed(1)
    fa = torch.randn(8, 2, 3)
    fb = fa + 0.8 * torch.randn(8, 2, 3)
    cells = torch.tensor([[0, 0], [0, 1], [1, 2]])
    pix = torch.stack([cells[:, 1] * 8 + 3.5, cells[:, 0] * 8 + 3.5], 1).float()
    world = torch.tensor([[0.0, 0, 0], [0.03, 0, 0], [2.0, 0, 0]])  # points 0 and 1 3 cm apart
    loss, acc = pretrain.pair_loss(fa, fb, cells, pix, temp=0.5, world=world, sigma=0.05)
    a = fa[:, cells[:, 0], cells[:, 1]].T.numpy().astype(np.float64)
    b = fb[:, cells[:, 0], cells[:, 1]].T.numpy().astype(np.float64)
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    b /= np.linalg.norm(b, axis=1, keepdims=True)
    s = a @ b.T / 0.5
    w = np.exp(-np.array([[0, 0.03, 2], [0.03, 0, 1.97], [2, 1.97, 0]]) ** 2 / (2 * 0.05 ** 2))
    w /= w.sum(1, keepdims=True)
    assert w[0, 1] == pytest.approx(np.exp(-0.18) / (1 + np.exp(-0.18)))  # 0.455: half a positive
    assert w[0, 2] < 1e-300  # 2 m away: a pure negative

    def soft_ce(m):
        logp = m - np.log(np.exp(m).sum(1, keepdims=True))
        return -np.mean((w * logp).sum(1))

    assert loss.item() == pytest.approx(0.5 * (soft_ce(s) + soft_ce(s.T)), rel=1e-5)
    hard, acc_hard = pretrain.pair_loss(fa, fb, cells, pix, temp=0.5)
    assert acc.item() == acc_hard.item()  # accuracy still counts the exact point only
    # features that make the two near points identical are what the soft loss prefers
    # over the one-hot loss: it costs less there than the one-hot loss does
    fb2 = fb.clone()
    fb2[:, 0, 1] = fb2[:, 0, 0]
    soft2, _ = pretrain.pair_loss(fa, fb2, cells, pix, temp=0.5, world=world, sigma=0.05)
    hard2, _ = pretrain.pair_loss(fa, fb2, cells, pix, temp=0.5)
    assert hard2.item() - hard.item() > soft2.item() - loss.item()
    # sigma -> 0 is the one-hot loss
    tiny, _ = pretrain.pair_loss(fa, fb, cells, pix, temp=0.5, world=world, sigma=1e-4)
    assert tiny.item() == pytest.approx(hard.item(), rel=1e-5)


def test_nn_match_accuracy_counts_lookups_within_one_cell():
    torch.manual_seed(0)
    fa = torch.randn(16, 5, 6)
    fb = fa + 0.01 * torch.randn(16, 5, 6)
    cells = torch.tensor([[r, c] for r in range(5) for c in range(6)])
    centres = torch.stack([cells[:, 1] * 8 + 3.5, cells[:, 0] * 8 + 3.5], 1).float()
    assert pretrain.nn_match_accuracy(fa, fb, cells, centres) == 1.0
    # the true position 6 px off the cell centre still counts; two cells (16 px) off does not
    assert pretrain.nn_match_accuracy(fa, fb, cells, centres + torch.tensor([6.0, 0.0])) == 1.0
    assert pretrain.nn_match_accuracy(fa, fb, cells, centres + torch.tensor([16.0, 0.0])) == 0.0
    # B's cells permuted: cell i is found where its feature moved to, right only when that place
    # is i itself or a 4-neighbour (8 px away)
    perm = torch.randperm(30)
    fbp = fb.reshape(16, 30)[:, perm].reshape(16, 5, 6)
    moved_to = torch.argsort(perm)
    right = ((centres[moved_to] - centres).norm(dim=1) <= 8).float().mean().item()
    assert right < 0.5
    assert pretrain.nn_match_accuracy(fa, fbp, cells, centres) == pytest.approx(right)


def _texture_tree(root):
    rng = np.random.default_rng(1)
    noise = lambda h, w: Image.fromarray((rng.random((h, w)) * 255).astype(np.uint8))  # noqa: E731
    kde = root / "wallpapers" / "Hills" / "contents"
    (kde / "images").mkdir(parents=True)
    noise(90, 160).save(kde / "images" / "160x90.png")
    noise(900, 1600).save(kde / "images" / "1600x900.jpg")
    noise(90, 160).save(kde / "screenshot.png")
    (root / "backgrounds").mkdir()
    noise(300, 400).save(root / "backgrounds" / "grain.webp")
    noise(16, 16).save(root / "backgrounds" / "icon.png")  # too small: skipped on load
    Image.new("L", (128, 128), 90).save(root / "backgrounds" / "flat.png")  # no texture: skipped
    (root / "backgrounds" / "notes.txt").write_text("not an image")
    arch = root / "oa"
    arch.mkdir()
    noise(128, 128).save(root / "wall.tga")
    noise(256, 256).save(root / "floor.jpg")
    with zipfile.ZipFile(arch / "pak.pk3", "w") as z:
        z.write(root / "wall.tga", "textures/base/wall.tga")
        z.write(root / "floor.jpg", "textures/base/floor.jpg")
        z.writestr("scripts/base.shader", "{}")
    (arch / "broken.pk3").write_bytes(b"not a zip")
    return (root / "backgrounds", root / "wallpapers"), arch


def test_texture_packages_discover_and_load(tmp_path):
    folders, arch = _texture_tree(tmp_path)
    entries = tp.discover(folders, arch)
    names = sorted(e.name.replace(str(tmp_path), "") for e in entries)
    assert names == sorted(["/backgrounds/flat.png", "/backgrounds/grain.webp", "/backgrounds/icon.png",
                            "/oa/pak.pk3:textures/base/floor.jpg", "/oa/pak.pk3:textures/base/wall.tga",
                            "/wallpapers/Hills/contents/images/1600x900.jpg"])
    loaded = {e.name.replace(str(tmp_path), ""): tp.load(e) for e in entries}
    assert loaded["/backgrounds/icon.png"] is None and loaded["/backgrounds/flat.png"] is None
    big = loaded["/wallpapers/Hills/contents/images/1600x900.jpg"]
    assert big.dtype == np.uint8 and max(big.shape) <= tp.MAX_SIDE and big.shape[1] > big.shape[0]
    assert loaded["/oa/pak.pk3:textures/base/wall.tga"].shape == (128, 128)


def test_texture_pools(monkeypatch):
    with pytest.raises(ValueError, match="unknown texture pool"):
        textures.texture(np.random.default_rng(0), "nope")
    # with no package installed, the packages pool falls back to the pretraining photographs
    monkeypatch.setattr(tp, "available", lambda: ())
    held = {id(textures.photo(n)) for n in textures.HELD_OUT_PHOTOS}
    rng = np.random.default_rng(0)
    for _ in range(30):
        t = textures.texture(rng, "packages")
        assert t.dtype == np.float32 and 0 <= t.min() and t.max() <= 1
        assert id(t) not in held


TINY = ["--height", "96", "--width", "128", "--views", "4", "--pairs", "2", "--points", "32",
        "--scenes", "2", "--threads", "1", "--device", "cpu"]


def test_pretrain_resumes_exports_and_initialises(tmp_path, monkeypatch):
    monkeypatch.setattr(pretrain, "load_or_render", _small_render)
    out = tmp_path / "run"
    assert pretrain.main(["--out", str(out), "--steps", "2", "--ckpt-every", "2", *TINY]) == 0
    assert pretrain.main(["--out", str(out), "--steps", "4", "--ckpt-every", "2", "--camera-effects", "1",
                          "--export", str(tmp_path / "enc.safetensors"), *TINY]) == 0
    rows = list(csv.DictReader(open(out / "log.csv")))
    assert [int(r["step"]) for r in rows] == [2, 4]  # resumed at 2, not restarted
    assert (out / "curve.png").stat().st_size > 0
    _, meta = load_tensors(tmp_path / "enc.safetensors")
    assert meta["steps"] == "4" and meta["textures"] == "skimage" and meta["arch"] == "fast_v0"
    assert meta["camera_effects"] == "1.0"
    assert isinstance(load_encoder(tmp_path / "enc.safetensors")[0], FastEncoder)
    # --init with zero steps exports exactly the initial weights
    torch.manual_seed(3)
    init = FastEncoder().eval()
    save_encoder(init, tmp_path / "init.safetensors")
    assert pretrain.main(["--out", str(tmp_path / "run2"), "--steps", "0", "--init",
                          str(tmp_path / "init.safetensors"), "--export", str(tmp_path / "same.safetensors"),
                          *TINY]) == 0
    a, _ = load_tensors(tmp_path / "init.safetensors")
    b, _ = load_tensors(tmp_path / "same.safetensors")
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def test_pretrain_packages_missing_is_a_clear_error(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(tp, "available", lambda: ())
    assert pretrain.main(["--out", str(tmp_path / "r"), "--steps", "1", "--textures", "packages", *TINY]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "install_textures.sh" in err[0] and "/usr/share/backgrounds" in err[0]


_cache: dict = {}


def _small_render(cache, seed, n_views, height, width, pool):
    """render_view_set memoised in-process (the CLI's own disk cache is covered by resume)."""
    key = (seed, n_views, height, width, pool)
    if key not in _cache:
        _cache[key] = render_view_set(seed, n_views, height, width, pool)
    return _cache[key]
