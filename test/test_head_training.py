"""Head training: whitening folded into the head, the time budget, its iteration arithmetic."""
from __future__ import annotations

import time

import numpy as np
import pytest
import torch

from acesel_ros.core.buffer import Buffer
from acesel_ros.core.errors import InputError
from acesel_ros.core.prepared import PreparedFrame
from acesel_ros.core.trainer import HeadData, epoch_iterations, iteration_seconds, train_head
from acesel_ros.core.whitening import fit_whitening, fold_into_linear
from tiny_config import TINY_FLAGS, tiny_preset


def correlated(n: int, c: int, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return ((torch.randn(n, c, generator=g) @ torch.randn(c, c, generator=g)).relu() + 0.1).half()


def test_whitening_gives_unit_covariance_on_the_top_directions():
    f = correlated(20_000, 48)
    w = fit_whitening(f, 16, np.random.default_rng(0))
    z = w.apply(f).double()
    assert z.shape == (20_000, 16)
    assert z.mean(0).abs().max() < 1e-3
    np.testing.assert_allclose(torch.cov(z.T).numpy(), np.eye(16), atol=2e-2)
    # the kept directions are the largest ones: their variance in f beats any dropped direction's
    x = f.double() - f.double().mean(0)
    evals = torch.linalg.eigvalsh(torch.cov(x.T)).flip(0)
    kept = (x @ (w.proj.double().T / w.proj.double().norm(dim=1))).var(0)
    assert kept.min() >= 0.9 * evals[15] and kept.min() > evals[16]


def test_fold_gives_the_same_layer_on_raw_features():
    f = correlated(3000, 32)
    w = fit_whitening(f, 8, np.random.default_rng(1))
    layer = torch.nn.Linear(8, 5)
    folded = fold_into_linear(layer, w, 32)
    assert folded.in_features == 32 and folded.out_features == 5
    with torch.no_grad():
        np.testing.assert_allclose(folded(f.float()).numpy(), layer(w.apply(f)).numpy(), atol=1e-4)


def test_whitening_rejects_bad_dims():
    with pytest.raises(InputError, match="whiten_dims"):
        fit_whitening(correlated(100, 8), 9, np.random.default_rng(0))
    with pytest.raises(InputError, match="whiten_dims"):
        tiny_preset(whiten_dims=-1)


def toy_buffer(n: int = 4000, frames: int = 4):
    """Features that determine their points: a trainable toy with exact reprojections."""
    g = torch.Generator().manual_seed(0)
    K = np.array([[200.0, 0, 80], [0, 200.0, 60], [0, 0, 1]])
    c2w = np.eye(4)
    pts = torch.rand(n, 3, generator=g) * torch.tensor([2.0, 1.5, 1.0]) + torch.tensor([-1.0, -0.75, 2.5])
    cam = pts.double().numpy()
    pix = cam @ K.T
    pix = torch.from_numpy((pix[:, :2] / pix[:, 2:3]).astype(np.float32))
    feats = torch.cat([pts, torch.randn(n, 29, generator=g) * 0.01], 1) @ torch.randn(32, 32, generator=g)
    buf = Buffer(feats=feats.half(), pix=pix, frame=torch.zeros(n, dtype=torch.int64), gt=pts,
                 gt_valid=torch.ones(n, dtype=torch.bool))
    posed = [PreparedFrame(f"f{i}", np.zeros((1, 1), np.uint8), K, c2w, None) for i in range(frames)]
    return buf, posed


@pytest.mark.parametrize("whiten, bound", [(0, 0.3), (16, 0.06)])
def test_trained_head_takes_raw_features_and_fits(whiten, bound):
    """On features mixed by a random matrix, 300 iterations fit the points; whitened features
    fit them several times better (raw: ~0.2 m, whitened: ~0.025 m median error)."""
    buf, posed = toy_buffer()
    cfg = tiny_preset(head_width=64, batch_size=512, whiten_dims=whiten)
    head, curve = train_head(buf, posed, np.array([0.0, 0.0, 3.0]), cfg, torch.device("cpu"),
                             np.random.default_rng(0), progress=False, iterations=300)
    assert head.inp.in_features == 32  # whitening folded back: a map of the usual layout
    assert len(curve) == 31 and curve[-1][0] == 299
    with torch.no_grad():
        err = (head(buf.feats.float()) - buf.gt).norm(dim=1)
    assert float(err.median()) < bound, float(err.median())  # an untrained head is ~1 m off


def test_the_budgeted_schedule_spans_at_most_the_epoch_cap():
    cfg = tiny_preset(epochs=10.0, batch_size=1000)
    assert epoch_iterations(1_000_000, cfg) == 10_000
    assert epoch_iterations(50_000, cfg) == 500  # 10 epochs of 50 batches
    assert epoch_iterations(100, cfg) == 10  # the batch shrinks to the buffer
    with pytest.raises(InputError, match="minutes"):
        tiny_preset(minutes=-1)
    with pytest.raises(InputError, match="fill_share"):
        tiny_preset(fill_share=1.0)


def test_iteration_seconds_is_the_cost_of_a_real_iteration():
    buf, posed = toy_buffer()
    small = tiny_preset(head_width=32, batch_size=256)
    big = tiny_preset(head_width=256, batch_size=4000)
    cpu = torch.device("cpu")
    t_small = iteration_seconds(HeadData.build(buf, posed, small, cpu, np.random.default_rng(0)), np.zeros(3), small)
    data = HeadData.build(buf, posed, big, cpu, np.random.default_rng(0))
    t_big = iteration_seconds(data, np.zeros(3), big)
    assert 0 < t_small < t_big
    t = time.perf_counter()
    train_head(buf, posed, np.zeros(3), big, cpu, np.random.default_rng(0), progress=False, iterations=10)
    per_it = (time.perf_counter() - t) / 10
    assert 0.3 * per_it < t_big < 3.0 * per_it


def test_train_head_trains_for_the_seconds_given():
    """With a budget the head trains as many iterations as fit, whatever the machine's speed:
    on a fake clock where each iteration takes 1 s, 40 s give about 39 (one second goes to
    preparation); a machine fast enough for the whole schedule stops at the epoch cap."""
    buf, posed = toy_buffer()
    cfg = tiny_preset(head_width=64, batch_size=512, epochs=1e6, whiten_dims=16)
    ticks = iter(np.arange(0.0, 1e6, 1.0))
    head, curve = train_head(buf, posed, np.zeros(3), cfg, torch.device("cpu"), np.random.default_rng(0),
                             progress=False, seconds=40.0, clock=lambda: float(next(ticks)))
    assert 37 <= curve[-1][0] + 1 <= 40
    assert head.inp.in_features == 32
    cfg = tiny_preset(head_width=64, batch_size=512, epochs=2.0)  # 2 epochs of 7 batches cap it
    _, curve = train_head(buf, posed, np.zeros(3), cfg, torch.device("cpu"), np.random.default_rng(0),
                          progress=False, seconds=30.0)
    assert curve[-1][0] + 1 == 15


def test_a_slower_machine_than_planned_still_ends_on_time():
    """The budgeted schedule follows the clock: planned for 1000 iterations in 10 s, on a
    machine where each one takes 0.5 s (a fake clock) training ends after about 20, with the
    learning rate at the end of its one-cycle schedule, as if the plan had been right."""
    from acesel_ros.core.trainer import fit, new_head

    buf, posed = toy_buffer()
    cfg = tiny_preset(head_width=32, batch_size=256)
    data = HeadData.build(buf, posed, cfg, torch.device("cpu"), np.random.default_rng(0))
    ticks = iter(np.arange(0.0, 1e4, 0.5))
    lrs = []
    head = new_head(data, np.zeros(3), cfg)
    orig_step = torch.optim.AdamW.step

    def spy(self, *a, **k):
        lrs.append(self.param_groups[0]["lr"])
        return orig_step(self, *a, **k)

    torch.optim.AdamW.step = spy
    try:
        curve = fit(data, head, cfg, 1000, False, "t", seconds=10.0, clock=lambda: float(next(ticks)))
    finally:
        torch.optim.AdamW.step = orig_step
    trained = curve[-1][0] + 1
    assert 19 <= trained <= 21 and len(lrs) == trained
    assert max(lrs) == pytest.approx(cfg.lr_max, rel=0.05)  # the peak was passed on the way
    assert lrs[-1] < 0.2 * cfg.lr_min  # and the last step is near the schedule's end (lr_max / 10 halfway)
    # without a clock limit the same call trains every planned iteration
    curve = fit(data, new_head(data, np.zeros(3), cfg), cfg, 25, False, "t")
    assert curve[-1][0] == 24 and len(curve) == 4


def test_fill_buffer_stops_when_told_but_after_one_full_pass():
    from acesel_ros.core.buffer import fill_buffer
    from acesel_ros.core.encoder import FastEncoder

    K = np.array([[60.0, 0, 32], [0, 60.0, 24], [0, 0, 1]])
    rng = np.random.default_rng(0)
    frames = [PreparedFrame(f"f{i}", rng.integers(0, 255, (48, 64), dtype=np.uint8), K, np.eye(4), None)
              for i in range(5)]
    cfg = tiny_preset(buffer_size=10_000, samples_per_image=4, sampling={"strategy": "random"})
    enc = FastEncoder().eval()
    full = fill_buffer(frames, enc, None, cfg, torch.device("cpu"), np.random.default_rng(1), progress=False)
    late = fill_buffer(frames, enc, None, cfg, torch.device("cpu"), np.random.default_rng(1), progress=False,
                       stop=lambda have: True)
    assert len(full) > 5 * 4 * 2  # without a deadline it makes many passes
    assert len(late) == 5 * 4  # told to stop at once: exactly one pass, 4 cells per frame
    assert sorted(late.frame.tolist()) == sorted(list(range(5)) * 4)


def test_acesel_map_minutes_records_its_budget_and_sizes_fill_and_head_to_it(tmp_path):
    """`acesel-map --minutes` end to end on a tiny room: the map records its budget, the buffer
    stopped early, the head's iterations came from the measured speed (not the preset's 1500),
    and the map passes the loader's checks. (That the run ends within its budget is
    `test_a_budgeted_map_ends_within_its_budget_on_a_fake_clock`.)"""
    import json

    from acesel_ros.cli.map import main as map_main
    from acesel_ros.core.mapcheck import check_map
    from acesel_lab.scenes.synthetic import generate_scene

    scene = generate_scene(tmp_path / "s", seed=4, n_train=8, n_test=1, height=120)
    out = tmp_path / "m.acesel"
    rc = map_main([str(scene), "--output", str(out), *TINY_FLAGS, "--minutes", "0.6", "--quiet",
                   "--sampling", "random", "--set", "buffer_size=400000", "--set", "whiten_dims=32"])
    assert rc == 0
    meta = check_map(out).metadata
    summary = meta["summary"]
    assert summary["budget_s"] == 36.0 and meta["config"]["minutes"] == 0.6
    assert summary["buffer"] < 400_000  # the fill's deadline stopped it, after at least one pass
    assert summary["buffer"] >= 8 * 100
    assert summary["heads"][0]["iterations"] != 1500 and summary["heads"][0]["iterations"] > 10
    assert json.dumps(summary)  # plain JSON
    assert summary["threads"] == torch.get_num_threads() and summary["seed"] == 0


def test_a_budget_map_says_how_to_make_it_again_and_that_schedule_repeats_exactly(tmp_path,
                                                                                capsys):
    """A budget map's printed fixed schedule trains the same buffer and iterations, and two
    maps on it (same seed, same threads) are identical tensor for tensor."""
    import shlex

    from acesel_ros.cli.map import main as map_main
    from acesel_ros.core.mapcheck import check_map
    from acesel_lab.scenes.synthetic import generate_scene

    scene = generate_scene(tmp_path / "s", seed=4, n_train=6, n_test=1, height=120)
    common = [str(scene), *TINY_FLAGS, "--quiet", "--seed", "3", "--sampling", "random",
              "--set", "buffer_size=20000", "--set", "whiten_dims=32"]
    assert map_main([*common, "--output", str(tmp_path / "b.acesel"), "--minutes", "0.3"]) == 0
    said = capsys.readouterr().out
    line = next(ln for ln in said.splitlines() if ln.startswith("the budget reached"))
    flags = shlex.split(line.split("threads): ", 1)[1])
    budget = check_map(tmp_path / "b.acesel").metadata["summary"]
    maps = []
    for name in ("f1.acesel", "f2.acesel"):
        assert map_main([*common, "--output", str(tmp_path / name), *flags]) == 0
        maps.append(check_map(tmp_path / name))
    fixed = maps[0].metadata["summary"]
    assert "fixed_schedule" not in fixed and fixed["budget_s"] is None
    assert fixed["heads"][0]["iterations"] == budget["heads"][0]["iterations"]
    assert fixed["buffer"] == budget["buffer"]
    a, b = maps[0].tensors, maps[1].tensors
    assert a.keys() == b.keys() and len(a) > 3
    for k in a:
        assert torch.equal(a[k], b[k]), k


def test_fill_stops_at_its_share_of_the_time_or_when_the_head_would_lack_epochs():
    from acesel_ros.core.trainer import fill_stop

    now = [100.0]
    cfg = tiny_preset(fill_share=0.4, min_epochs=10.0)
    stop = fill_stop(deadline=200.0, head_rate=1000.0, cfg=cfg, clock=lambda: now[0])
    now[0] = 120.0  # 80 s left: the head can pass over 8000 features 10 times
    assert not stop(7999) and stop(8001)
    now[0] = 140.1  # past 40 % of the 100 s: stop whatever the buffer
    assert stop(0)


class FakeMachine:
    """A clock (seconds) on which encoding an image and an optimiser step (a head iteration)
    each take one second, and everything else no time."""

    def __init__(self, encoder_loader):
        self.t, self._load = 0.0, encoder_loader

    def __call__(self) -> float:
        return self.t

    def load_encoder(self, path, device):
        model, sha = self._load(path, device)
        machine = self

        class Encoder:
            arch = model.arch

            def __call__(self, x):
                machine.t += 1.0
                return model(x)
        return Encoder(), sha

    def optimiser_step(self, step):
        def timed(opt, *a, **kw):
            self.t += 1.0
            return step(opt, *a, **kw)
        return timed


def test_a_budgeted_map_ends_within_its_budget_on_a_fake_clock(tmp_path, monkeypatch):
    """A one-minute budget on a machine where every image and every head iteration takes a
    second (FakeMachine): the whole run, from train_map's call to its return, ends within
    budget_s plus one head iteration (the slack: the last iteration may end past the head's
    share), and it used the time it had rather than stopping early (57 s: all but the 3 s
    kept for writing the map, which takes no time here). Ignoring the budget fails it: an
    untimed head trains its 1500 iterations (1525 s in all), an unbounded fill makes 50 passes
    over the 6 images (311 s)."""
    from acesel_ros.core import trainer
    from acesel_ros.data.ace_layout import read_ace_folder
    from acesel_lab.scenes.synthetic import generate_scene

    scene = generate_scene(tmp_path / "s", seed=4, n_train=6, n_test=1, height=120)
    frames = read_ace_folder(scene, "train")
    machine = FakeMachine(trainer.load_encoder)
    monkeypatch.setattr(trainer, "load_encoder", machine.load_encoder)
    monkeypatch.setattr(torch.optim.AdamW, "step", machine.optimiser_step(torch.optim.AdamW.step))
    cfg = tiny_preset(image_height=120, head_width=32, batch_size=256, buffer_size=400_000, minutes=1.0,
                      min_epochs=1.0, sampling={"strategy": "random"}, device="cpu")
    summary = trainer.train_map(frames, tmp_path / "m.acesel", cfg, progress=False, clock=machine)
    elapsed, slack = machine.t, 1.0  # from 0, the clock's time at the call
    assert summary["budget_s"] == 60.0
    assert elapsed <= summary["budget_s"] + slack, (elapsed, summary["time_s"])
    assert summary["time_s"]["total"] <= summary["budget_s"]
    assert elapsed >= summary["budget_s"] - trainer.SAVE_RESERVE_S - 1  # it trained until its deadline
    iterations = summary["heads"][0]["iterations"]
    assert iterations >= 20 and iterations < trainer.epoch_iterations(summary["buffer"], cfg)
    assert summary["buffer"] < 400_000 and summary["time_s"]["buffer"] >= 6  # one pass at least


def test_fill_buffer_records_attention_only_for_a_selection_that_asks():
    """An attention memory selection makes the fill record each row's attention rank and its
    attention ∩ edge membership, whatever the sampling; with attention_edge sampling every
    row is a member, with random sampling only some are."""
    from acesel_ros.core.attention import SpatialAttention
    from acesel_ros.core.buffer import fill_buffer
    from acesel_ros.core.encoder import CHANNELS, FastEncoder

    K = np.array([[60.0, 0, 32], [0, 60.0, 24], [0, 0, 1]])
    rng = np.random.default_rng(0)
    frames = [PreparedFrame(f"f{i}", rng.integers(0, 255, (48, 64), dtype=np.uint8), K, np.eye(4), None)
              for i in range(5)]
    torch.manual_seed(0)  # the untrained networks' weights: the ranks below depend on them
    enc, att = FastEncoder().eval(), SpatialAttention(CHANNELS).eval()
    got = {}
    for strategy, selection in [("random", "random"), ("random", "attention_edge"),
                                ("attention_edge", "attention")]:
        cfg = tiny_preset(buffer_size=600, samples_per_image=20, sampling={"strategy": strategy},
                          memory_selection=selection)
        got[strategy, selection] = fill_buffer(frames, enc, att, cfg, torch.device("cpu"),
                                               np.random.default_rng(1), progress=False)
    plain = got["random", "random"]
    assert plain.attention is None and plain.informative is None
    mixed = got["random", "attention_edge"]
    np.testing.assert_array_equal(mixed.feats.numpy(), plain.feats.numpy())  # the same draw
    assert 0.0 < float(mixed.informative.float().mean()) < 1.0
    assert float(mixed.attention.min()) > 0.0 and float(mixed.attention.max()) <= 1.0
    assert 0.3 < float(mixed.attention.mean()) < 0.7  # uniform cells: about half way
    paper = got["attention_edge", "attention"]
    # the attention ∩ edge cells rank above the image's cells drawn uniformly (the widened
    # blocks of 48 cells let some lower-ranked cells in: 0.56-0.62 over six weight seeds)
    assert bool(paper.informative.all())
    assert float(paper.attention.mean()) > float(mixed.attention.mean()) + 0.03
    sub = paper.subset(torch.arange(len(paper)) < 10)
    assert len(sub.attention) == 10 == len(sub.informative)
