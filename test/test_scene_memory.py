"""The scene memory: lookup against a float brute force, its labels, its place in the map file
(checked like every other tensor) and in the localizer (one more head)."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from acesel_ros.core import mapfile
from acesel_ros.core.buffer import Buffer
from acesel_ros.core.config import preset
from acesel_ros.core.errors import ConfigError, MapFormatError
from acesel_ros.core.geometry import pose_error
from acesel_ros.core.head import RegressionHead
from acesel_ros.core.localizer import Localizer
from acesel_ros.core.mapcheck import check_map
from acesel_ros.core.prepared import PreparedFrame
from acesel_ros.core.scene_memory import KEY_SCALE, SceneMemory, build_memory
from acesel_ros.core import trainer
from acesel_ros.core.memory_build import scene_memory
from acesel_ros.data.ace_layout import read_ace_folder
from acesel_lab.scenes.synthetic import generate_scene
from tiny_config import tiny_preset


def encoder_like(n: int, seed: int = 0) -> torch.Tensor:
    """Non-negative, correlated 512-d rows, as the encoder's features are."""
    g = torch.Generator().manual_seed(seed)
    return (torch.randn(n, 48, generator=g) @ torch.randn(48, 512, generator=g)).relu().half()


def test_lookup_finds_each_row_and_agrees_with_a_float_search():
    feats = encoder_like(6000)
    coords = torch.randn(6000, 3, generator=torch.Generator().manual_seed(1))
    mem = build_memory(feats, coords, 32, np.random.default_rng(0))
    assert mem.keys.dtype == torch.int8 and mem.keys.shape == (6000, 32)
    assert float((mem.keys.float() / KEY_SCALE).norm(dim=1).sub(1).abs().max()) < 0.03
    # a row's own feature finds the row, and so its coordinate
    own = mem.lookup(feats.float())
    assert float((own == coords).all(1).float().mean()) > 0.995
    # a perturbed copy finds the same row as a float32 search over unquantised keys does
    noisy = feats.float() + 0.1 * feats.float().std() * torch.randn(6000, 512, generator=torch.Generator().manual_seed(2))
    exact_keys = torch.nn.functional.normalize(
        (feats.float() - mem.mean) @ mem.proj.T, dim=1)
    exact = (mem.query_keys(noisy) @ exact_keys.T).argmax(1)
    assert float((mem.nearest(noisy) == exact).float().mean()) > 0.97
    assert float((exact == torch.arange(6000)).float().mean()) > 0.5  # the noise is not trivial
    assert int(mem.nearest(noisy).max()) < 6000  # 6000 rows are searched as 47 blocks of 128


def test_a_padding_row_never_wins():
    """130 rows are searched as 2 blocks of 128, the last 126 of them padding. Where every real
    cosine is -1, a zero padding key would score 0 and win without its -3 bias."""
    keys = torch.zeros(130, 4, dtype=torch.int8)
    keys[:, 0] = 127
    mem = SceneMemory(torch.zeros(4), torch.eye(4), keys, torch.arange(390.0).reshape(130, 3))
    idx = mem.nearest(torch.tensor([[-1.0, 0.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0]]))
    assert idx.tolist() == [0, 0]  # ties go to the first row
    assert mem.lookup(torch.tensor([[-1.0, 0.0, 0.0, 0.0]])).tolist() == [[0.0, 1.0, 2.0]]


def test_memory_tensors_round_trip():
    mem = build_memory(encoder_like(1000), torch.randn(1000, 3), 16, np.random.default_rng(0))
    t = mem.tensors()
    assert {k: (v.dtype, tuple(v.shape)) for k, v in t.items()} == {
        "memory.mean": (torch.float32, (512,)), "memory.proj": (torch.float32, (16, 512)),
        "memory.keys": (torch.int8, (1000, 16)), "memory.coords": (torch.float32, (1000, 3))}
    back = SceneMemory.from_tensors(t)
    q = encoder_like(50, seed=5).float()
    assert torch.equal(back.lookup(q), mem.lookup(q))
    assert SceneMemory.from_tensors({"head0.centre": torch.zeros(3)}) is None


def test_memory_rows_take_depth_where_known_and_the_head_of_their_region_elsewhere():
    n = 4000
    g = torch.Generator().manual_seed(0)
    buf = Buffer(feats=encoder_like(n), pix=torch.rand(n, 2, generator=g),
                 frame=torch.arange(n) % 4, gt=torch.randn(n, 3, generator=g),
                 gt_valid=torch.arange(n) % 2 == 0)
    heads = []
    for value in (5.0, -7.0):  # head j predicts the constant point (value, value, value)
        h = RegressionHead(512, 16, 0, centre=(value,) * 3)
        torch.nn.init.zeros_(h.fc3.weight)
        torch.nn.init.zeros_(h.fc3.bias)
        heads.append(h.eval())
    labels = np.array([0, 1, 1, 0])  # frame -> head
    # four frames from one camera centre: no ray pair has parallax, so nothing is triangulated
    frames = [PreparedFrame(f"f{i}", np.zeros((48, 64), np.uint8), np.array([[50.0, 0, 32], [0, 50.0, 24], [0, 0, 1]]),
                            np.eye(4), None) for i in range(4)]
    cfg = preset("cpu", memory_rows=1000, memory_dims=16)
    built = scene_memory(buf, heads, labels, frames, cfg, np.random.default_rng(0))
    mem = built.memory
    assert mem.rows == 1000 and built.triangulated_rows == 0
    assert built.depth_rows + built.head_rows == 1000
    # each memory row is a buffer row: with depth its ground truth, without it the constant
    # of the head its frame's region is assigned to (frames 0, 3 -> head 0; 1, 2 -> head 1)
    gt = {tuple(np.round(r, 5)) for r in buf.gt[buf.gt_valid].numpy()}
    n_gt = sum(tuple(np.round(r, 5)) in gt for r in mem.coords.numpy())
    n_h0 = int(((mem.coords - 5.0).abs().sum(1) < 1e-4).sum())
    n_h1 = int(((mem.coords + 7.0).abs().sum(1) < 1e-4).sum())
    assert n_gt + n_h0 + n_h1 == 1000
    assert 400 < n_gt < 600 and 150 < n_h0 < 350 and 150 < n_h1 < 350
    # a buffer without ground truth (an input mapped without depth, none recovered): all the head's
    bare = Buffer(buf.feats, buf.pix, buf.frame, buf.gt, torch.zeros(n, dtype=torch.bool))
    mem2 = scene_memory(bare, heads, labels, frames, cfg, np.random.default_rng(0)).memory
    assert int(((mem2.coords - 5.0).abs().sum(1) < 1e-4).sum() + ((mem2.coords + 7.0).abs().sum(1) < 1e-4).sum()) == 1000


def test_memory_rows_without_depth_are_triangulated_from_the_mapping_poses():
    from test_triangulation import K, orbit, views

    points = np.random.default_rng(5).uniform([-1, -1, 4], [1, 1, 6], (300, 3))
    c2ws = orbit(9, step_deg=5.0, step_m=0.2)
    pix, frame, pid = views(points, c2ws)
    feats = encoder_like(len(points), seed=7)[pid]  # a point looks the same in every frame
    buf = Buffer(feats=feats, pix=torch.from_numpy(pix).float(), frame=torch.from_numpy(frame),
                 gt=torch.zeros(len(pid), 3), gt_valid=torch.zeros(len(pid), dtype=torch.bool))
    frames = [PreparedFrame(f"f{i}", np.zeros((480, 640), np.uint8), K, T, None) for i, T in enumerate(c2ws)]
    head = RegressionHead(512, 16, 0, centre=(9.0,) * 3)
    torch.nn.init.zeros_(head.fc3.weight)
    torch.nn.init.zeros_(head.fc3.bias)
    cfg = preset("cpu", memory_rows=1500, memory_dims=32)
    built = scene_memory(buf, [head.eval()], np.zeros(9, np.int64), frames, cfg, np.random.default_rng(0))
    assert built.depth_rows == 0 and built.triangulated_rows > 1400
    assert built.triangulated_rows + built.head_rows == 1500
    # each memory row's coordinate: its true point if triangulated, the head's constant if not
    truth = torch.from_numpy(points).float()
    d = torch.cdist(built.memory.coords, truth).min(1).values
    on_head = (built.memory.coords - 9.0).abs().sum(1) < 1e-4
    assert int(on_head.sum()) == built.head_rows
    tri = d[~on_head]  # a point's rows in other frames are not all in the memory, so some matches are wrong
    assert float(tri.median()) < 1e-3 and float((tri < 0.02).float().mean()) > 0.95


def test_memory_settings_are_checked():
    with pytest.raises(ConfigError, match="memory_rows"):
        preset("cpu", memory_rows=-1)
    with pytest.raises(ConfigError, match="memory_dims"):
        preset("cpu", memory_dims=0)


MEMORY_BUILD_S = 7.0  # what building the memory takes on the fixture's clock


@pytest.fixture(scope="module")
def memory_map(tmp_path_factory):
    """A tiny map with a memory, trained on a clock that stands still except while the memory
    is built, which takes MEMORY_BUILD_S on it (the run has no budget: the clock only times it)."""
    root = tmp_path_factory.mktemp("memory")
    scene = generate_scene(root / "scene", seed=11, n_train=60, n_test=12, height=240)
    frames = read_ace_folder(scene, "train")
    out = root / "scene.acesel"
    now = [100.0]

    def timed_build(*args):
        built = scene_memory(*args)
        now[0] += MEMORY_BUILD_S
        return built

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(trainer, "scene_memory", timed_build)
        cfg = tiny_preset(max_iterations=200, memory_rows=20_000, memory_dims=64)
        summary = trainer.train_map(frames, out, cfg, progress=False, clock=lambda: now[0])
    return root, scene, out, summary


def test_a_map_with_a_memory_is_checked_and_sized(memory_map):
    root, _, out, summary = memory_map
    info = check_map(out).info
    assert (info.memory_rows, info.memory_dims) == (20_000, 64)
    assert summary["memory_rows"] == 20_000
    # the memory's time is the span of its build, and the run's total holds it and nothing else
    assert summary["time_s"] == {"attention": 0.0, "buffer": 0.0, "heads": 0.0, "pose_depth": 0.0,
                                 "memory": MEMORY_BUILD_S, "total": MEMORY_BUILD_S}
    labels = summary["memory_labels"]
    assert sum(labels.values()) == 20_000 and labels["depth"] > 15_000  # the generated room has depth
    from acesel_ros.cli.map import memory_line

    assert memory_line(summary) == (f", scene memory of 20000 rows (labels: {labels['depth']} from depth, "
                                    f"{labels['triangulated']} triangulated, {labels['head']} by the head)")
    assert memory_line({"memory_rows": 0, "memory_labels": None}) == ""
    # a header that claims another size is refused, naming the tensor and the fields
    checked = check_map(out)
    meta = {**checked.metadata, "memory_rows": 20_001}
    bad = root / "bad.acesel"
    mapfile.save_map(bad, dict(checked.tensors), meta)
    with pytest.raises(MapFormatError, match=r"memory\.keys has shape \[20000, 64\], but memory_rows 20001, memory_dims 64 imply \[20001, 64\]"):
        check_map(bad)
    # and one whose tensors lack the memory its metadata announces
    mapfile.save_map(bad, {k: v for k, v in checked.tensors.items() if not k.startswith("memory.")},
                     checked.metadata)
    with pytest.raises(MapFormatError, match="memory.coords is missing.*memory_rows 20000"):
        check_map(bad)


def test_the_localizer_solves_from_the_memory_when_the_head_knows_nothing(memory_map):
    """With every head output zeroed the head predicts one point for all cells (no pose); the
    memory alone then localizes the queries, and the result names it as the source."""
    root, scene, out, _ = memory_map
    checked = check_map(out)
    tensors = dict(checked.tensors)
    tensors["head0.fc3.weight"] = torch.zeros_like(tensors["head0.fc3.weight"])
    tensors["head0.fc3.bias"] = torch.zeros_like(tensors["head0.fc3.bias"])
    blind = root / "blind.acesel"
    mapfile.save_map(blind, tensors, checked.metadata)
    loc = Localizer(blind, device="cpu")
    assert loc.memory is not None and loc.memory.rows == 20_000
    errors, sources = [], []
    for f in read_ace_folder(scene, "test"):
        r = loc.localize(f.load_image(), f.K)
        sources.append(r.head)
        errors.append(pose_error(r.pose, f.pose)[::-1] if r.ok else (np.inf, np.inf))  # (m, deg)
        assert "memory_ms" in r.timings
    good = sum(t < 0.10 and a < 5.0 for t, a in errors)
    assert good >= 8, errors  # the zeroed head alone localizes none
    assert all(s == 1 for s, (t, _) in zip(sources, errors) if np.isfinite(t))


def test_the_memory_pose_goes_first_and_the_heads_answer_where_it_finds_none(memory_map, tmp_path):
    """A memory whose coordinates are one point finds no pose, so the heads answer, exactly as
    in the map without a memory; a working memory answers every query it finds a pose for,
    whatever the head's inlier count."""
    from acesel_lab.diagnostics.memory_split import without_memory

    root, scene, out, _ = memory_map
    checked = check_map(out)
    tensors = {**checked.tensors, "memory.coords": torch.zeros_like(checked.tensors["memory.coords"])}
    deaf = root / "deaf_memory.acesel"
    mapfile.save_map(deaf, tensors, checked.metadata)
    with_deaf, plain, full = (Localizer(p, device="cpu") for p in (deaf, without_memory(out, tmp_path), out))
    frames = read_ace_folder(scene, "test")
    head_runs = []  # the heads' forward pass runs only where the memory found no pose
    heads_of_full = full.head_coords
    full.head_coords = lambda feats: head_runs.append(1) or heads_of_full(feats)
    memory_answers = 0
    for f in frames:
        a, b = with_deaf.localize(f.load_image(), f.K), plain.localize(f.load_image(), f.K)
        assert a.head == 0 and a.ok == b.ok and a.inliers == b.inliers
        if a.ok:
            assert np.allclose(a.pose, b.pose)
        assert a.timings["head_ms"] > 0
        r = full.localize(f.load_image(), f.K)
        memory_answers += r.head == 1 and r.ok
        assert r.head == 0 or r.ok
        assert (r.timings["head_ms"] == 0) == (r.head == 1 and r.ok)
    assert memory_answers >= 8
    assert len(head_runs) == len(frames) - memory_answers


def test_the_lab_strips_a_memory_into_a_valid_map_of_the_same_heads(memory_map, tmp_path):
    from acesel_lab.diagnostics.memory_split import without_memory

    _, _, out, _ = memory_map
    plain = without_memory(out, tmp_path)
    a, b = check_map(out), check_map(plain)
    assert b.info.memory_rows == 0 and not any(k.startswith("memory.") for k in b.tensors)
    assert {k: v for k, v in a.tensors.items() if not k.startswith("memory.")}.keys() == b.tensors.keys()
    assert all(torch.equal(a.tensors[k], b.tensors[k]) for k in b.tensors)
    assert Localizer(plain, device="cpu").memory is None
