"""Numeric unit tests of the engine: loss, attention, sampling, head, buffer geometry, config."""
import math

import cv2
import numpy as np
import pytest
import torch

from acesel_ros.core.attention import SpatialAttention
from acesel_ros.core.buffer import augment
from acesel_ros.core.config import LossConfig, MappingConfig, SamplingConfig, preset
from acesel_ros.core.encoder import AceEncoder, FastEncoder, feature_centres, load_encoder, save_encoder
from acesel_ros.core.errors import ConfigError, InputError
from acesel_ros.core.head import RegressionHead
from acesel_ros.core.loss import per_prediction_loss, reprojection_loss, tau
from acesel_ros.core.sampling import (attention_edge_cells, candidate_cells, edge_cells,
                                      mixed_sample, sample_cells, top_fraction)
from tiny_config import tiny_preset


def _cam(K, w2c, n):
    return (torch.as_tensor(K, dtype=torch.float32).expand(n, 3, 3),
            torch.as_tensor(w2c, dtype=torch.float32).expand(n, 3, 4))


def test_tau_schedule_matches_ace():
    cfg = LossConfig()
    assert tau(0.0, cfg) == pytest.approx(51.0)
    assert tau(0.6, cfg) == pytest.approx(math.sqrt(1 - 0.36) * 50 + 1)
    assert tau(1.0, cfg) == pytest.approx(1.0)


def test_reprojection_loss_equals_hand_computed_values():
    cfg = LossConfig()
    K = np.array([[100.0, 0, 50], [0, 100, 40], [0, 0, 1]])
    w2c = np.hstack([np.eye(3), [[0.0], [0.0], [1.0]]])  # camera 1 m behind the world origin
    # point A: world (0.1, 0, 1) -> cam (0.1, 0, 2) -> pixel (55, 40); observed at (58, 44): r = 5
    # point B: behind the camera (cam z = -1) -> invalid, pulled to 10 m on the ray of (50, 40)
    pred = torch.tensor([[0.1, 0.0, 1.0], [0.0, 0.0, -2.0]])
    pix = torch.tensor([[58.0, 44.0], [50.0, 40.0]])
    Kt, W = _cam(K, w2c, 2)
    per, valid, err = per_prediction_loss(pred, pix, Kt, W, 0.0, cfg)
    t0 = 51.0
    assert valid.tolist() == [True, False]
    assert err[0].item() == pytest.approx(5.0, abs=1e-4)
    assert per[0].item() == pytest.approx(t0 * math.tanh(5.0 / t0), rel=1e-5)
    # invalid target: camera-frame (0, 0, 10) -> world (0, 0, 9); distance from (0, 0, -2) = 11
    assert per[1].item() == pytest.approx(11.0, rel=1e-5)
    loss, stats = reprojection_loss(pred, pix, Kt, W, 0.0, cfg)
    assert loss.item() == pytest.approx((t0 * math.tanh(5 / t0) + 11.0) / 2, rel=1e-5)
    assert stats["inlier10"] == pytest.approx(0.5)
    # with a ground-truth coordinate the 3-D term adds depth_weight * distance
    gt = torch.tensor([[0.1, 0.0, 1.3], [0.0, 0.0, 0.0]])
    per3, _, _ = per_prediction_loss(pred, pix, Kt, W, 0.0, cfg, gt, torch.tensor([True, False]))
    assert per3[0].item() == pytest.approx(per[0].item() + cfg.depth_weight * 0.3, rel=1e-5)
    assert per3[1].item() == pytest.approx(per[1].item(), rel=1e-6)


def test_hard_clamp_and_near_plane_make_predictions_invalid():
    cfg = LossConfig()
    K = np.array([[100.0, 0, 50], [0, 100, 40], [0, 0, 1]])
    w2c = np.hstack([np.eye(3), np.zeros((3, 1))])
    pred = torch.tensor([[20.0, 0.0, 1.0], [0.0, 0.0, 0.05]])  # 2000 px off; 5 cm deep
    Kt, W = _cam(K, w2c, 2)
    _, valid, _ = per_prediction_loss(pred, torch.tensor([[50.0, 40.0]] * 2), Kt, W, 0.5, cfg)
    assert valid.tolist() == [False, False]


def test_attention_maps_sum_to_one_and_shapes():
    torch.manual_seed(0)
    att = SpatialAttention()
    x = torch.randn(2, 512, 9, 13)
    first, refined = att.maps(x)
    assert first.shape == refined.shape == (2, 8, 9, 13)
    assert torch.allclose(first.sum((2, 3)), torch.ones(2, 8), atol=1e-5)
    assert torch.allclose(refined.sum((2, 3)), torch.ones(2, 8), atol=1e-5)
    scores, enhanced = att(x)
    assert scores.shape == (2, 9, 13) and enhanced.shape == x.shape
    assert torch.allclose(scores.mean((1, 2)), torch.ones(2), atol=1e-4)
    assert torch.allclose(enhanced.norm(dim=1), torch.full((2, 9, 13), math.sqrt(512)), atol=1e-3)
    # each partition is weighted by its own map: scaling partition 0's input changes only
    # partition 0's maps (grouped convolutions)
    x2 = x.clone()
    x2[:, :64] *= 3
    f2, _ = att.maps(x2)
    assert not torch.allclose(f2[:, 0], first[:, 0]) and torch.allclose(f2[:, 1:], first[:, 1:])


def test_top_fraction_and_edge_sampler():
    scores = np.arange(20, dtype=float).reshape(4, 5)
    m = top_fraction(scores, 0.3)
    assert m.sum() == 6 and set(scores[m]) == {14, 15, 16, 17, 18, 19}
    # an image with one vertical edge at x = 40: only cells of column 4 (pixels 32..39)
    # and 5 (40..47) may hold edge pixels
    img = np.zeros((48, 96), np.uint8)
    img[:, 40:] = 200
    cfg = SamplingConfig()
    edges = cv2.Canny(img, cfg.canny_low, cfg.canny_high) > 0
    cells = edge_cells(edges, 6, 12)
    cols = set(np.nonzero(cells)[1])
    assert cells.any() and cols <= {4, 5}
    mask = candidate_cells("edge", img, None, 6, 12, cfg)
    assert (mask == cells).all()
    # attention ∩ edge: with high attention only on the left half, the edge survives and is
    # widened by gamma = 7 px: cells whose centre lies within 7 px of the edge pixels
    sc = np.zeros((6, 12))
    sc[:, :6] = 1.0
    ae = attention_edge_cells(sc, edges, SamplingConfig(sigma=0.5, gamma_px=7.0))
    centres_x = feature_centres(6, 12)[0, :, 0].numpy()
    edge_x = np.nonzero(edges.any(0))[0]
    near = np.array([np.min(np.abs(edge_x - cx)) <= 7 for cx in centres_x])
    assert ae.any() and (ae.any(0) <= near).all()
    # with attention only on the right side far from the edge, nothing survives
    sc2 = np.zeros((6, 12))
    sc2[:, 9:] = 1.0
    assert not attention_edge_cells(sc2, edges, SamplingConfig(sigma=0.25, gamma_px=7.0)).any()
    rng = np.random.default_rng(0)
    picked = sample_cells(cells, 3, rng)
    assert len(picked) == 3 and all(cells[r, c] for r, c in picked)


def test_mixed_sample_adds_the_random_share_from_outside_the_mask():
    valid = np.ones((10, 10), bool)
    valid[9] = False                                  # last row outside the warped image
    mask = np.zeros((10, 10), bool)
    mask[0, :] = True                                 # 10 strategy cells
    rng = np.random.default_rng(0)
    # few strategy cells: all 10 are taken, plus round(10 * 0.3 / 0.7) = 4 from outside
    cells = mixed_sample(mask, valid, 1024, 0.3, rng)
    inside = mask[cells[:, 0], cells[:, 1]]
    assert len(cells) == 14 and inside.sum() == 10 and len({tuple(c) for c in cells}) == 14
    assert valid[cells[:, 0], cells[:, 1]].all()      # never an invalid cell
    # many strategy cells: n = 20 splits 15 / 5 at share 0.25
    big = np.zeros((10, 10), bool)
    big[:6] = True
    cells = mixed_sample(big, valid, 20, 0.25, rng)
    assert len(cells) == 20 and big[cells[:, 0], cells[:, 1]].sum() == 15
    # share 0 is exactly the strategy's own sampler (same draws)
    a = mixed_sample(big, valid, 20, 0.0, np.random.default_rng(5))
    b = sample_cells(big, 20, np.random.default_rng(5))
    assert (a == b).all()
    # nothing outside the mask: only the mask's cells
    cells = mixed_sample(valid, valid, 30, 0.5, rng)
    assert len(cells) == 15 and valid[cells[:, 0], cells[:, 1]].all()
    with pytest.raises(InputError, match="random_share"):
        preset("cpu", sampling={"random_share": 1.0})


def test_augment_affine_maps_pixels_back_exactly():
    rng = np.random.default_rng(1)
    img = (np.random.default_rng(2).random((60, 80)) * 255).astype(np.uint8)
    cfg = tiny_preset()
    warped, A, valid = augment(img, cfg, rng)
    # a pixel of the warped image, mapped back, lands where the same grey value came from
    Ainv = cv2.invertAffineTransform(A)
    ys, xs = np.nonzero(cv2.erode(valid.astype(np.uint8), np.ones((9, 9))) > 0)
    for y, x in list(zip(ys, xs))[::97][:20]:
        ox, oy = Ainv @ [x, y, 1.0]
        ref = cv2.getRectSubPix(img.astype(np.float32), (1, 1), (float(ox), float(oy)))[0, 0]
        assert abs(float(warped[y, x]) - ref) < 2.0


def test_head_is_homogeneous_and_centred():
    head = RegressionHead(width=32, blocks=1, centre=(1.0, 2.0, 3.0))
    with torch.no_grad():
        for p in head.parameters():
            p.zero_()
        head.fc3.bias.copy_(torch.tensor([1.0, -2.0, 0.5, 0.0]))
    out = head(torch.randn(5, 512))
    w = math.log(2) + RegressionHead.W_MIN  # softplus(0) + w_min
    expect = torch.tensor([1.0 / w + 1, -2.0 / w + 2, 0.5 / w + 3])
    assert torch.allclose(out, expect.expand(5, 3), atol=1e-5)


def test_encoder_interface_and_roundtrip(tmp_path):
    for enc in (FastEncoder().eval(), AceEncoder().eval()):
        with torch.no_grad():
            y = enc(torch.zeros(1, 1, 64, 96))
        assert y.shape == (1, 512, 8, 12)
    enc = FastEncoder().eval()
    save_encoder(enc, tmp_path / "e.safetensors")
    loaded, sha = load_encoder(tmp_path / "e.safetensors")
    x = torch.randn(1, 1, 48, 64)
    with torch.no_grad():
        assert torch.equal(loaded(x), enc(x))
    assert len(sha) == 64
    # ACE's layout loads from a plain state_dict .pt (weights_only)
    torch.save(AceEncoder().state_dict(), tmp_path / "ace.pt")
    ace, sha2 = load_encoder(tmp_path / "ace.pt")
    assert ace.arch == "ace" and sha2 != sha
    torch.save({"conv1.weight": torch.zeros(3)}, tmp_path / "bad.pt")
    with pytest.raises(InputError, match="bad.pt"):
        load_encoder(tmp_path / "bad.pt")


def test_presets_and_bad_config():
    assert preset("paper").buffer_size == 8_000_000 and preset("paper").batch_size == 5120
    assert preset("cpu", sampling={"strategy": "edge"}).sampling.strategy == "edge"
    # cpu_wide is cpu with 3x the buffer, 3x the iterations and the
    # paper's head width, nothing else; the lab's cpu_long is it with cpu's head width
    from acesel_lab.presets import preset as lab_preset
    short, wide = preset("cpu").to_dict(), preset("cpu_wide").to_dict()
    long_ = lab_preset("cpu_long").to_dict()
    assert {k for k in short if short[k] != wide[k]} == {"buffer_size", "max_iterations", "head_width"}
    assert (wide["buffer_size"], wide["max_iterations"]) == (3 * short["buffer_size"], 3 * short["max_iterations"])
    assert {k for k in long_ if long_[k] != wide[k]} == {"head_width"} and long_["head_width"] == 256
    assert wide["head_width"] == preset("paper").head_width == 512
    with pytest.raises(InputError, match="unknown preset 'cpu_long'"):
        preset("cpu_long")  # not a product preset
    from acesel_ros.cli.map import build_parser
    from acesel_ros.core.config import resolve_preset
    assert build_parser().parse_args(["in", "--output", "m"]).preset == "auto"
    assert (resolve_preset("auto"), resolve_preset("cpu"), resolve_preset("cpu_wide")) == ("budget", "cpu", "cpu_wide")
    assert preset("budget").pose_depth.enabled and not preset("cpu_wide").pose_depth.enabled
    # an override of one field of a nested table keeps the preset's others in that table
    assert preset("budget", pose_depth={"agree": 8}).pose_depth.enabled
    edge = preset("budget", sampling={"strategy": "edge"}).sampling
    assert (edge.strategy, edge.random_share) == ("edge", 0.5)
    assert preset("budget", sampling={"random_share": 0.0}).sampling.strategy == "attention_edge"
    with pytest.raises(InputError, match="preset"):
        preset("fast")
    with pytest.raises(InputError, match="preset: 'auto' is a name for 'budget'"):
        preset("auto")
    with pytest.raises(InputError, match="sampling"):
        preset("cpu", sampling={"strategy": "best"})


def test_acesel_map_default_is_budget_with_and_without_depth(tmp_path, capsys, monkeypatch):
    """The default preset on the same tiny room, with its depth and with --no-depth: both maps
    are `budget`'s (a memory, a 256-wide head, a time budget); without depth the frames' depth
    is recovered from the poses and labels memory rows as a depth camera's would (the sweep
    itself is test_pose_depth's: here its answer is replaced by a known depth of 2 m on the
    left half of each frame, too small a room for the sweep to find much); --set and --minutes
    apply, and a bad value is refused before the input is read."""
    from acesel_lab.scenes.synthetic import generate_scene
    from acesel_ros.cli.map import main as map_main
    from acesel_ros.core import trainer
    from acesel_ros.core.mapcheck import check_map
    from acesel_ros.core.pose_depth import RecoveredDepth

    def half_known(frames, *args, **kwargs):
        depths = [np.zeros(f.grey.shape, np.float32) for f in frames]
        for d in depths:
            d[:, : d.shape[1] // 2] = 2.0
        return RecoveredDepth(depths, 100, 50, 0.5, 32.0, 0.1)
    monkeypatch.setattr(trainer, "recover_depth", half_known)

    scene = generate_scene(tmp_path / "s", seed=6, n_train=8, n_test=1, height=120)
    small = ["--set", "image_height=120", "--set", "buffer_size=20000", "--set", "max_iterations=20",
             "--set", "attention_iterations=5", "--set", "memory_rows=2000", "--minutes", "0.4"]
    assert map_main([str(scene), "--output", str(tmp_path / "d.acesel"), *small]) == 0
    out = capsys.readouterr().out
    assert "preset budget" in out and "recovered from the poses" not in out
    assert map_main([str(scene), "--output", str(tmp_path / "rgb.acesel"), "--no-depth", *small]) == 0
    out = capsys.readouterr().out
    assert "preset budget" in out and "depth recovered from the poses for" in out
    d, rgb = (check_map(tmp_path / f"{n}.acesel").metadata for n in ("d", "rgb"))
    for m in (d, rgb):
        assert (m["head_width"], m["config"]["memory_rows"], m["config"]["whiten_dims"]) == (256, 2000, 128)
        assert 0 < m["memory_rows"] <= 2000  # a memory of the buffer's rows (fewer where the budget cut the fill)
        assert m["config"]["minutes"] == 0.4
    assert d["summary"]["with_depth"] and d["summary"]["pose_depth"] is None
    assert not rgb["summary"]["with_depth"] and rgb["summary"]["pose_depth"]["coverage"] == 0.5
    rows, labels = rgb["memory_rows"], rgb["summary"]["memory_labels"]
    assert 0.3 * rows < labels["depth"] < 0.7 * rows  # the rows on the left halves: about half
    assert map_main([str(tmp_path / "missing"), "--output", str(tmp_path / "x.acesel"),
                     "--set", "fill_share=2"]) == 2
    assert "--set fill_share: must lie in (0, 1)" in capsys.readouterr().err


def test_config_errors_name_the_field_and_the_cli_names_its_flag():
    """The library names the config field; acesel-map names its own flag for the fields that
    have one, and `--set FIELD` for the others."""
    from acesel_ros.cli.common import mapping_config
    from acesel_ros.cli.map import FLAGS

    with pytest.raises(ConfigError) as err:
        preset("cpu", heads=0)
    assert err.value.field == "heads" and str(err.value) == "heads: must lie in [1, 64], got 0"
    assert "--" not in str(err.value)
    with pytest.raises(InputError, match=r"^--heads: must lie in \[1, 64\], got 0$"):
        mapping_config("cpu", {"heads": 0}, FLAGS)
    with pytest.raises(InputError, match=r"^--minutes: must be at least 0"):
        mapping_config("cpu", {"minutes": -1.0}, FLAGS)
    with pytest.raises(InputError, match=r"^--set fill_share: must lie in \(0, 1\)"):
        mapping_config("cpu", {"fill_share": 2.0}, FLAGS)
    with pytest.raises(InputError, match=r"^--set sampling.random_share: "):
        mapping_config("cpu", {"sampling": {"random_share": 1.0}}, FLAGS)
    assert "test" not in __import__("acesel_ros.core.config", fromlist=["PRESETS"]).PRESETS


def test_head_iterations_are_capped_by_epochs_of_the_buffer():
    """max_iterations is a cap; `epochs` passes over the actual buffer is the other one. A
    400 k buffer at 20 epochs of 5120 allows 1562 iterations, so `--set max_iterations=2700` on
    the cpu buffer trains 1562, and 8100 on a 924 k buffer trains 3610."""
    from acesel_ros.core.trainer import head_iterations
    assert head_iterations(400_000, preset("cpu")) == 900
    assert head_iterations(400_000, preset("cpu", max_iterations=2700)) == 1562
    assert head_iterations(924_271, preset("cpu_wide")) == 2700
    assert head_iterations(924_271, preset("cpu_wide", max_iterations=8100)) == 3610
    assert head_iterations(924_271, preset("cpu_wide", max_iterations=0)) == 3610
    assert head_iterations(100, preset("cpu")) == 20  # batch shrinks to the buffer: 20 epochs
    assert head_iterations(1, preset("cpu", epochs=0.01)) == 1


def test_ensemble_of_two_heads_end_to_end(tmp_path):
    """--heads 2: frames split by k-means on camera positions, one head each, both stored,
    and the localizer tries both and reports which one won."""
    from acesel_ros.core import mapfile
    from acesel_ros.core.localizer import Localizer
    from acesel_ros.core.trainer import train_map
    from acesel_ros.data.ace_layout import read_ace_folder
    from acesel_lab.scenes.synthetic import generate_scene

    scene = generate_scene(tmp_path / "s", seed=5, n_train=24, n_test=2, height=120)
    cfg = tiny_preset(heads=2, image_height=120, buffer_size=8000, max_iterations=40,
                 attention_iterations=5)
    summary = train_map(read_ace_folder(scene, "train"), tmp_path / "m.acesel", cfg, progress=False)
    assert len(summary["heads"]) == 2 and sum(h["frames"] for h in summary["heads"]) == 24
    assert all(h["frames"] > 0 for h in summary["heads"])
    assert [h["iterations"] for h in summary["heads"]] == [40, 40]  # the cap, not 100 epochs
    tensors, meta = mapfile.load_map(tmp_path / "m.acesel")
    assert meta["num_heads"] == 2 and len(meta["cluster_centres"]) == 2
    assert {k.split(".")[0] for k in tensors} == {"attention", "head0", "head1"}
    loc = Localizer(tmp_path / "m.acesel", min_inliers=4)
    f = read_ace_folder(scene, "test")[0]
    assert loc.localize(f.load_image(), f.K).head in (0, 1)


def test_overlay_frames_span_plain_to_textured():
    from types import SimpleNamespace

    from acesel_ros.core.plots import overlay_frames

    rng = np.random.default_rng(0)
    frames = []
    for i in range(40):  # frame i: a grey image with i random bright squares (edge density grows with i)
        g = np.full((96, 128), 100, np.uint8)
        for _ in range(i):
            x, y = rng.integers(0, 118), rng.integers(0, 86)
            g[y:y + 8, x:x + 8] = 220
        frames.append(SimpleNamespace(grey=g, idx=i))
    picks = overlay_frames(frames, tiny_preset())
    ids = [f.idx for f in picks]
    assert len(ids) == 3 and ids == sorted(ids) and len(set(ids)) == 3
    assert ids[0] < 14 and ids[2] > 30  # a plain view and a textured one, not three alike


def test_attention_target_is_the_loss_over_its_mean():
    from acesel_ros.core.trainer import attention_target

    loss = torch.tensor([1.0, 2.0, 3.0, 0.5])
    assert torch.allclose(attention_target(loss), loss / 1.625)
    assert torch.allclose(attention_target(torch.zeros(3)), torch.zeros(3))  # no division by 0
    # with depth recovered from the poses, the cells left without one cost the image's worst
    unknown = torch.tensor([False, True, False, True])
    assert torch.allclose(attention_target(loss, unknown), torch.tensor([1.0, 3.0, 3.0, 3.0]) / 2.5)
    assert torch.allclose(attention_target(loss, torch.ones(4, dtype=torch.bool)), loss / 1.625)  # none known


def test_rejected_options_are_gone():
    """Photometric jitter of the mapping images and scoring unknown-depth cells as the worst
    were measured and did not help; their fields are removed, and an old name is refused."""
    names = set(MappingConfig.__dataclass_fields__)
    assert not {"aug_brightness", "aug_contrast", "aug_shading", "aug_gamma",
                "attention_unknown_depth"} & names
    with pytest.raises(ConfigError, match="aug_brightness: unknown configuration field"):
        preset("cpu", aug_brightness=0.3)
    with pytest.raises(ConfigError, match="sampling.sigmaa: unknown"):
        preset("cpu", sampling={"sigmaa": 0.2})



def test_every_bound_takes_its_edges_and_refuses_just_beyond_them():
    """core/config.py's BOUNDS, each end: an included end is accepted and a value 0.001 beyond
    it refused, an open end is refused and a value 0.001 inside it accepted; the message names
    the field and says the range."""
    import re

    from acesel_ros.core.config import BOUNDS, field_value

    def cfg(name, value):
        group, _, short = name.rpartition(".")
        return preset("cpu", **({group: {short: value}} if group else {name: value}))

    checked = 0
    for name, b in BOUNDS.items():
        for end, is_open, inward in ((b.lo, b.lo_open, 1e-3), (b.hi, b.hi_open, -1e-3)):
            if end is None:
                continue
            inside, beyond = (end + inward, end) if is_open else (end, end - inward)
            assert field_value(cfg(name, inside), name) == inside
            with pytest.raises(ConfigError, match=f"^{re.escape(name)}: must {re.escape(b.text())}, got "):
                cfg(name, beyond)
            checked += 1
    assert checked == 32  # 17 lower ends, 15 upper
    with pytest.raises(ConfigError, match=r"^whiten_dims: must lie in \[0, 512\] \(0 = off\), got 513$"):
        preset("cpu", whiten_dims=513)
    assert preset("cpu", whiten_dims=512).whiten_dims == 512
