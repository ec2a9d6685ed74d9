"""A map file is untrusted input: every loader refuses a crafted map with one line naming the
file and the field, before any module is built or buffer sized (core/mapcheck.py).

One small real map is written per module (two fresh heads, an attention network and a scene
memory, stored the way the trainer stores them); each case mutates its metadata, its tensors or
its bytes and checks three loaders: `check_map`, the CLI (`acesel-localize`, exit 2, one stderr
line) and the node's localizer factory. No real-device head or attention network may be built
on the way to a refusal, so every case is bounded by construction, whatever the fields say.
Which fields need cases is decided by a map the trainer itself writes (`trained`)."""
from __future__ import annotations

import json
import struct
import sys

import numpy as np
import pytest
import torch
from torch import nn

from acesel_ros.cli import localize
from acesel_ros.core import maplayout
from acesel_ros.core.attention import SpatialAttention
from acesel_ros.core.config import MappingConfig
from acesel_ros.core.encoder import load_encoder
from acesel_ros.core.errors import MapFormatError
from acesel_ros.core.head import RegressionHead
from acesel_ros.core.mapcheck import MAP_FORMAT, check_map
from acesel_ros.core.mapfile import (DTYPE_BYTES, FORMAT_VERSION, METADATA_KEY, save_map,
                                     save_tensors)
from tiny_config import tiny_preset

WIDTH, BLOCKS, HEIGHT = 32, 1, 64
CENTRES = [[1.0, 2.0, 3.0], [-4.0, 0.5, 2.0]]
MEMORY_ROWS, MEMORY_DIMS = 256, 8


@pytest.fixture(scope="module")
def enc():
    model, sha = load_encoder(None, "cpu")
    return sha, model.arch


def fresh_contents(enc) -> tuple[dict, dict]:
    """(tensors, metadata) of a small map with freshly initialised modules, stored as the
    trainer has always stored them: head parameters fp16, the centre fp32, attention fp32, the
    memory's mean, projection and coordinates fp32 and its unit-length keys x 127 int8.
    Written out here, independent of core/maplayout.py, so that a layout change that stops
    reading existing maps fails this file."""
    torch.manual_seed(0)
    tensors = {}
    for j, c in enumerate(CENTRES):
        head = RegressionHead(width=WIDTH, blocks=BLOCKS, centre=c)
        for name, v in head.state_dict().items():
            tensors[f"head{j}.{name}"] = (v.float() if name == "centre" else v.half()).contiguous()
    for name, v in SpatialAttention().state_dict().items():
        tensors[f"attention.{name}"] = v.float().contiguous()
    keys = torch.nn.functional.normalize(torch.randn(MEMORY_ROWS, MEMORY_DIMS), dim=1)
    tensors.update({"memory.mean": torch.rand(512), "memory.proj": torch.randn(MEMORY_DIMS, 512),
                    "memory.keys": (127 * keys).round().to(torch.int8),
                    "memory.coords": torch.randn(MEMORY_ROWS, 3)})
    sha, arch = enc
    meta = {"format": MAP_FORMAT, "encoder_sha256": sha, "encoder_arch": arch,
            "image_height": HEIGHT, "head_width": WIDTH, "head_blocks": BLOCKS,
            "num_heads": len(CENTRES), "cluster_centres": CENTRES,
            "memory_rows": MEMORY_ROWS, "memory_dims": MEMORY_DIMS,
            "config": MappingConfig(image_height=HEIGHT, head_width=WIDTH).to_dict(),
            "summary": {"frames": 2, "heads": [{"centre": c} for c in CENTRES]}}
    return tensors, meta


@pytest.fixture(scope="module")
def good(tmp_path_factory, enc):
    d = tmp_path_factory.mktemp("good")
    tensors, meta = fresh_contents(enc)
    path = d / "good.acesel"
    save_map(path, tensors, meta)
    return path, tensors, meta


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    from acesel_lab.scenes.synthetic import generate_scene
    return generate_scene(tmp_path_factory.mktemp("scene") / "s", seed=3, n_train=2, n_test=1,
                          height=HEIGHT)


TRAINED_MEMORY_ROWS = 300


@pytest.fixture(scope="module")
def trained(tmp_path_factory, scene):
    """A map the trainer itself writes (tiny: two frames, two iterations, with a memory)."""
    from acesel_ros.core.trainer import train_map
    from acesel_ros.data.ace_layout import read_ace_folder

    cfg = tiny_preset(image_height=HEIGHT, head_width=WIDTH, buffer_size=2000, max_iterations=2,
                      attention_iterations=2, batch_size=256, device="cpu",
                      memory_rows=TRAINED_MEMORY_ROWS, memory_dims=MEMORY_DIMS)
    path = tmp_path_factory.mktemp("trained") / "trained.acesel"
    train_map(read_ace_folder(scene, "train"), path, cfg, progress=False)
    return path


@pytest.fixture
def no_real_modules(monkeypatch):
    """Records every RegressionHead / SpatialAttention built off the meta device."""
    built = []
    for cls in (RegressionHead, SpatialAttention):
        init = cls.__init__

        def wrapped(self, *a, _init=init, _cls=cls, **kw):
            if torch.empty(0).device.type != "meta":
                built.append(_cls.__name__)
            _init(self, *a, **kw)

        monkeypatch.setattr(cls, "__init__", wrapped)
    return built


# ----- how a case is written -----

def _rewrite_header(raw: bytes, edit) -> bytes:
    """`raw` with its JSON header replaced by edit(header dict), data bytes unchanged."""
    (n,) = struct.unpack("<Q", raw[:8])
    header = json.loads(raw[8:8 + n])
    edit(header)
    text = json.dumps(header).encode()
    return struct.pack("<Q", len(text)) + text + raw[8 + n:]


def _meta_case(change):
    def write(path, tensors, meta):
        m = json.loads(json.dumps(meta))
        change(m)
        save_map(path, tensors, m)
    return write


def _set(field, value):
    return _meta_case(lambda m: m.__setitem__(field, value))


def _drop(field):
    return _meta_case(lambda m: m.pop(field))


def _raw_meta(text_of):
    """Metadata written verbatim (what save_map would refuse to write)."""
    def write(path, tensors, meta):
        save_tensors(path, tensors, {METADATA_KEY: text_of(meta)})
    return write


def _tensor_case(change):
    def write(path, tensors, meta):
        t = dict(tensors)
        change(t)
        save_map(path, t, meta)
    return write


def _replace(name, fn):
    return _tensor_case(lambda t: t.__setitem__(name, fn(t[name])))


def _bytes_case(change):
    def write(path, tensors, meta, good_path):
        path.write_bytes(change(good_path.read_bytes()))
    write.needs_good = True
    return write


def _poison(value, every=False):
    def fn(v):
        v = v.clone()
        if every:
            v.fill_(value)
        else:
            v.view(-1)[v.numel() // 2] = value
        return v
    return fn


def _grow_last(header):
    """The last tensor claims 1000 more rows than the file holds (offsets consistent)."""
    last = max((k for k in header if k != "__metadata__"),
               key=lambda k: header[k]["data_offsets"][1])
    e = header[last]
    row = DTYPE_BYTES[e["dtype"]] * int(np.prod(e["shape"][1:]))
    e["shape"][0] += 1000
    e["data_offsets"][1] += 1000 * row


def _gap(header):
    names = sorted((k for k in header if k != "__metadata__"),
                   key=lambda k: header[k]["data_offsets"][0])
    header[names[1]]["data_offsets"] = [o + 2 for o in header[names[1]]["data_offsets"]]


def _all_weights_nan(t):
    for k in list(t):
        if t[k].is_floating_point():  # the memory's int8 keys hold no NaN
            t[k] = torch.full_like(t[k], float("nan"))


def _more_heads(n):
    def change(m):
        m["num_heads"] = n
        m["cluster_centres"] = (CENTRES * n)[:n]
    return _meta_case(change)


CASES = {
    # metadata fields: out of range, wrong type, missing
    "image_height_huge": (_set("image_height", 200000), ["image_height 200000", "[32, 4096]"]),
    "image_height_negative": (_set("image_height", -5), ["image_height -5"]),
    "image_height_below_min": (_set("image_height", 31), ["image_height 31"]),
    "image_height_above_max": (_set("image_height", 4097), ["image_height 4097"]),
    "image_height_string": (_set("image_height", "64"), ["image_height '64'", "not an int"]),
    "image_height_float": (_set("image_height", 64.0), ["image_height 64.0", "not an int"]),
    "image_height_bool": (_set("image_height", True), ["image_height True", "not an int"]),
    "image_height_missing": (_drop("image_height"), ["no image_height"]),
    "head_width_huge": (_set("head_width", 65536), ["head_width 65536", "out of range"]),
    "head_width_zero": (_set("head_width", 0), ["head_width 0", "out of range"]),
    "head_width_null": (_set("head_width", None), ["head_width None", "not an int"]),
    "head_width_larger_than_file": (_set("head_width", 4096),
                                    ["head_width 4096", "[4096, 512]", "[32, 512]"]),
    "head_width_smaller_than_tensors": (_set("head_width", 16), ["head_width 16", "[16, 512]"]),
    "head_blocks_million": (_set("head_blocks", 1_000_000),
                            ["head_blocks 1000000", "out of range"]),
    "head_blocks_negative": (_set("head_blocks", -1), ["head_blocks -1"]),
    "head_blocks_list": (_set("head_blocks", [1]), ["head_blocks [1]", "not an int"]),
    "head_blocks_more_than_stored": (_set("head_blocks", 2), ["head0.blocks.1.", "missing",
                                                              "head_blocks 2"]),
    "head_blocks_fewer_than_stored": (_set("head_blocks", 0),
                                      ["unexpected tensor 'head0.blocks.0.", "head_blocks 0"]),
    "num_heads_huge": (_set("num_heads", 100000), ["num_heads 100000", "out of range"]),
    "num_heads_zero": (_set("num_heads", 0), ["num_heads 0"]),
    "num_heads_string": (_set("num_heads", "2"), ["num_heads '2'"]),
    "num_heads_more_than_stored": (_more_heads(3), ["tensor head2.", "missing", "num_heads 3"]),
    "num_heads_fewer_than_stored": (_more_heads(1), ["unexpected tensor 'head1.", "num_heads 1,"]),
    "cluster_centres_wrong_count": (_set("cluster_centres", CENTRES[:1]),
                                    ["cluster_centres", "num_heads (2)"]),
    "cluster_centres_not_points": (_set("cluster_centres", [[1, 2], [3, 4]]), ["cluster_centres"]),
    "cluster_centres_string": (_set("cluster_centres", "x"), ["cluster_centres 'x'"]),
    "cluster_centres_beyond_float": (_set("cluster_centres", [[10 ** 400, 0, 0], [0, 0, 0]]),
                                     ["cluster_centres [[1000"]),
    "cluster_centres_nan": (_raw_meta(lambda m: json.dumps(  # NaN: what save_map refuses
        {**m, "format_version": FORMAT_VERSION,
         "cluster_centres": [[float("nan"), 0, 0], [0, 0, 0]]})), ["cluster_centres [[nan"]),
    "encoder_arch_unknown": (_set("encoder_arch", "resnet"), ["encoder_arch 'resnet'"]),
    "encoder_arch_missing": (_drop("encoder_arch"), ["encoder_arch None"]),
    "encoder_sha256_other": (_set("encoder_sha256", "f" * 64), ["made with encoder ffffffff"]),
    "format_other": (_set("format", "other-map"), ["format 'other-map'"]),
    "format_missing": (_drop("format"), ["format None"]),
    "format_version_other": (_raw_meta(lambda m: json.dumps({**m, "format_version": 7})),
                             ["format version 7"]),
    "memory_rows_negative": (_set("memory_rows", -1), ["memory_rows -1", "out of range"]),
    "memory_rows_huge": (_set("memory_rows", 10 ** 8), ["memory_rows 100000000", "[0, 10000000]"]),
    "memory_rows_string": (_set("memory_rows", "256"), ["memory_rows '256'", "not an int"]),
    "memory_rows_more_than_stored": (_set("memory_rows", 300), [
        "tensor memory.keys has shape [256, 8]", "memory_rows 300, memory_dims 8 imply [300, 8]"]),
    "memory_rows_zero_with_a_memory": (_set("memory_rows", 0), ["unexpected tensor 'memory.coords'"]),
    "memory_rows_missing_with_a_memory": (_drop("memory_rows"), ["unexpected tensor 'memory.coords'"]),
    "memory_dims_zero": (_set("memory_dims", 0), ["memory_dims 0", "[1, 512]"]),
    "memory_dims_huge": (_set("memory_dims", 513), ["memory_dims 513", "out of range"]),
    "memory_dims_float": (_set("memory_dims", 8.0), ["memory_dims 8.0", "not an int"]),
    "memory_dims_missing": (_drop("memory_dims"), ["no memory_dims"]),
    "memory_dims_larger_than_stored": (_set("memory_dims", 16), [
        "tensor memory.proj has shape [8, 512]", "memory_dims 16 imply [16, 512]"]),
    "config_not_object": (_set("config", "fast"), ["config 'fast'", "JSON object"]),
    "summary_not_object": (_set("summary", [1]), ["summary [1]", "JSON object"]),
    "metadata_not_json": (_raw_meta(lambda m: "{broken"), ["not valid JSON"]),
    # tensors: truncated, reshaped, wrong dtype, missing, unexpected, not finite
    "attention_truncated": (_replace("attention.squeeze.weight",
                                     lambda v: v.reshape(-1)[:3].clone()),
                            ["tensor attention.squeeze.weight", "shape [3]", "[8, 64, 1, 1]"]),
    "head_weight_transposed": (_replace("head0.inp.weight", lambda v: v.t().contiguous()),
                               ["tensor head0.inp.weight", "shape [512, 32]", "[32, 512]"]),
    "head_bias_truncated": (_replace("head1.fc3.bias", lambda v: v[:3].clone()),
                            ["tensor head1.fc3.bias", "shape [3]", "[4]"]),
    "centre_reshaped": (_replace("head0.centre", lambda v: v.reshape(1, 3).clone()),
                        ["tensor head0.centre", "shape [1, 3]"]),
    "head_weight_fp32": (_replace("head1.fc1.weight", lambda v: v.float()),
                         ["tensor head1.fc1.weight", "dtype F32", "expected F16"]),
    "centre_fp16": (_replace("head1.centre", lambda v: v.half()),
                    ["tensor head1.centre", "dtype F16", "expected F32"]),
    "attention_fp64": (_replace("attention.refine.bias", lambda v: v.double()),
                       ["tensor attention.refine.bias", "dtype F64"]),
    "head_tensor_missing": (_tensor_case(lambda t: t.pop("head0.fc2.bias")),
                            ["tensor head0.fc2.bias is missing"]),
    "attention_tensor_missing": (_tensor_case(lambda t: t.pop("attention.spatial.weight")),
                                 ["tensor attention.spatial.weight is missing"]),
    "unexpected_tensor": (_tensor_case(lambda t: t.__setitem__("extra", torch.zeros(2))),
                          ["unexpected tensor 'extra'"]),
    "unexpected_head_tensor": (_tensor_case(lambda t: t.__setitem__("head0.whiten.weight",
                                                                    torch.zeros(4).half())),
                               ["unexpected tensor 'head0.whiten.weight'"]),
    "memory_keys_fp32": (_replace("memory.keys", lambda v: v.float()),
                         ["tensor memory.keys", "dtype F32", "expected I8"]),
    "memory_tensor_missing": (_tensor_case(lambda t: t.pop("memory.mean")),
                              ["tensor memory.mean is missing", "memory_rows 256, memory_dims 8"]),
    "nan_memory_coords": (_replace("memory.coords", _poison(float("nan"))),
                          ["tensor memory.coords", "non-finite", ": 1 of 768"]),
    "every_weight_nan": (_tensor_case(_all_weights_nan), ["non-finite", "tensor "]),
    "one_inf_in_a_head": (_replace("head1.fc3.weight", _poison(float("inf"))),
                          ["tensor head1.fc3.weight", "non-finite", ": 1 of 128"]),
    "nan_centre": (_replace("head0.centre", _poison(float("nan"), every=True)),
                   ["tensor head0.centre", "non-finite", ": 3 of 3"]),
    "nan_attention": (_replace("attention.spatial.bias", _poison(float("nan"))),
                      ["tensor attention.spatial.bias", "non-finite"]),
    # bytes: the header and the file's size disagree
    "file_cut_short": (_bytes_case(lambda raw: raw[:-2]), ["truncated", "data_offsets"]),
    "header_claims_more": (_bytes_case(lambda raw: _rewrite_header(raw, _grow_last)),
                           ["truncated", "data_offsets"]),
    "trailing_bytes": (_bytes_case(lambda raw: raw + b"\0" * 16),
                       ["16 bytes beyond the data_offsets"]),
    "offsets_leave_a_gap": (_bytes_case(lambda raw: _rewrite_header(raw, _gap)),
                            ["overlap or leave a gap"]),
    "offsets_disagree_with_shape": (_bytes_case(lambda raw: _rewrite_header(
        raw, lambda h: h["head0.fc3.bias"].__setitem__("shape", [5]))),
        ["head0.fc3.bias", "F16 [5] needs 10"]),
}


@pytest.fixture(params=sorted(CASES))
def bad(request, good, tmp_path):
    good_path, tensors, meta = good
    write, words = CASES[request.param]
    path = tmp_path / f"{request.param}.acesel"
    if getattr(write, "needs_good", False):
        write(path, tensors, meta, good_path)
    else:
        write(path, tensors, meta)
    return path, words


def _check_message(msg: str, path, words):
    assert "\n" not in msg and str(path) in msg, msg
    for w in words:
        assert w in msg, (w, msg)


# ----- the good map -----

def test_good_map_is_described(good, enc):
    path, tensors, meta = good
    m = check_map(path, encoder_sha256=enc[0])
    info = m.info
    assert (info.format_version, info.encoder_sha256, info.encoder_arch) == (FORMAT_VERSION, *enc)
    assert (info.image_height, info.head.width, info.head.blocks, info.num_heads) == (
        HEIGHT, WIDTH, BLOCKS, 2)
    assert info.centres == tuple(tuple(c) for c in CENTRES)
    assert info.cluster_centres == tuple(tuple(c) for c in CENTRES)
    assert info.has_attention and info.file_bytes == path.stat().st_size
    assert set(m.tensors) == set(tensors)
    assert all(torch.equal(m.tensors[k], tensors[k]) for k in tensors)
    with pytest.raises(Exception):
        info.image_height = 1  # frozen


def test_good_map_localizes_through_the_cli(good, scene, tmp_path, capsys):
    out = tmp_path / "poses.csv"
    rc = localize.main(["--map", str(good[0]), str(scene), "--output", str(out), "--quiet",
                        "--device", "cpu"])
    assert rc == 0, capsys.readouterr().err
    assert out.read_text().splitlines()[0].startswith("name,ok,")
    assert len(out.read_text().splitlines()) == 2


def test_map_without_attention_is_accepted(good, enc, tmp_path):
    _, tensors, meta = good
    path = tmp_path / "no_att.acesel"
    save_map(path, {k: v for k, v in tensors.items() if not k.startswith("attention.")}, meta)
    assert check_map(path, enc[0]).info.has_attention is False


def test_a_map_the_trainer_writes_loads(trained):
    from acesel_ros.core.localizer import Localizer

    loc = Localizer(trained, device="cpu")
    info = loc.map
    assert (info.image_height, info.head.width, info.num_heads, info.has_attention) == (
        HEIGHT, WIDTH, 1, True)
    assert (info.memory_rows, info.memory_dims) == (TRAINED_MEMORY_ROWS, MEMORY_DIMS)
    assert len(loc.heads) == 1 and loc.image_height == HEIGHT and loc.memory.rows == TRAINED_MEMORY_ROWS
    assert all(np.isfinite(c).all() for c in info.centres)


def test_expected_tensors_follow_the_module(good, enc, tmp_path, monkeypatch):
    """A head variant with one more layer changes what is written and what is expected with no
    table to edit: maps written with it load, maps without the layer are refused by name."""
    class Whitened(RegressionHead):
        def __init__(self, *a, **kw):
            super().__init__(*a, **kw)
            self.whiten = nn.Linear(512, 512)

    monkeypatch.setattr(maplayout, "RegressionHead", Whitened)
    _, tensors, meta = good
    old_map = good[0]
    with pytest.raises(MapFormatError, match="tensor head0.whiten.bias is missing"):
        check_map(old_map, enc[0])
    new = {k: v for k, v in tensors.items() if not k.startswith("head")}
    for j, c in enumerate(CENTRES):
        new.update(maplayout.head_tensors(Whitened(width=WIDTH, blocks=BLOCKS, centre=c), j))
    assert new["head1.whiten.weight"].dtype == torch.float16
    assert new["head1.centre"].dtype == torch.float32
    path = tmp_path / "whitened.acesel"
    save_map(path, new, meta)
    m = check_map(path, enc[0])
    head = maplayout.build_head(m.tensors, m.info.head, 1)
    assert isinstance(head, Whitened) and head.whiten.weight.dtype == torch.float32


def test_image_height_override_is_bounded(good):
    from acesel_ros.core.errors import InputError
    from acesel_ros.core.localizer import Localizer
    for h in (-5, 200000, 31):
        with pytest.raises(InputError, match=f"image_height: {h} is out of range"):
            Localizer(good[0], device="cpu", image_height=h)
    assert Localizer(good[0], device="cpu", image_height=96).image_height == 96


# ----- every mutated map, through every loader -----

def test_check_map_refuses(bad, enc, no_real_modules):
    path, words = bad
    with pytest.raises(MapFormatError) as e:
        check_map(path, encoder_sha256=enc[0])
    _check_message(str(e.value), path, words)
    assert no_real_modules == []


def test_cli_refuses_with_exit_2_and_one_line(bad, tmp_path, capsys, no_real_modules):
    path, words = bad
    out = tmp_path / "x.csv"
    rc = localize.main(["--map", str(path), str(tmp_path / "queries"), "--output", str(out)])
    captured = capsys.readouterr()
    assert rc == 2, captured.err
    lines = captured.err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("acesel-localize: error: map file "), lines
    _check_message(lines[0], path, words)
    assert not out.exists() and no_real_modules == []


def test_node_factory_refuses(bad, no_real_modules):
    from acesel_ros.ros.localizer_node import default_localizer_factory
    path, words = bad
    with pytest.raises(MapFormatError) as e:
        default_localizer_factory(map_path=str(path), encoder_path=None, device="cpu",
                                  min_inliers=10, image_height=None)
    _check_message(str(e.value), path, words)
    assert no_real_modules == []


def test_node_refuses_a_bad_map_with_one_line_and_exit_2(good, tmp_path):
    """The node's behaviour for any bad map (docs/ros_node.md): one error line, exit 2."""
    import subprocess

    from ros_harness import ROOT, node_env
    _, tensors, meta = good
    path = tmp_path / "tall.acesel"
    save_map(path, tensors, {**meta, "image_height": 200000})
    r = subprocess.run([sys.executable, "-m", "acesel_ros.ros.localizer_node", "--ros-args",
                        "-p", f"map_path:={path}", "-p", "device:=cpu"],
                       env=node_env(tmp_path), cwd=ROOT, capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("acesel-localizer: error: map file "), lines
    _check_message(lines[0], path, ["image_height 200000"])


# Fields of `config`, the training settings a map records: informational, like `summary`. The
# engine reads none of them (every shape the localizer needs is a top-level field with cases
# above; `test_config_and_summary_are_informational` holds it to that), so `check_map` checks
# only that each is a JSON object (config_not_object, summary_not_object). A new field the
# trainer records must be added here, or be read by the engine and get cases of its own.
INFORMATIONAL_CONFIG = {
    "image_height", "buffer_size", "samples_per_image", "batch_size", "epochs", "max_iterations",
    "lr_min", "lr_max", "aug_scale", "aug_rotation_deg", "head_width", "head_blocks",
    "whiten_dims", "use_depth", "attention_iterations", "attention_images", "attention_entropy",
    "minutes", "fill_share", "min_epochs", "heads", "memory_rows", "memory_dims",
    "memory_selection", "seed", "device", "sampling", "loss", "pose_depth",
    *(f"sampling.{f}" for f in ("strategy", "sigma", "gamma_px", "canny_low", "canny_high",
                                "random_share")),
    *(f"loss.{f}" for f in ("tau_max", "tau_min", "hard_clamp_px", "depth_min", "depth_max",
                            "invalid_depth", "depth_weight")),
    *(f"pose_depth.{f}" for f in ("enabled", "neighbours", "planes", "dims", "max_disparity", "agree",
                                  "rel_tol")),
}


def _case_fields(fields) -> set:
    """The metadata fields the cases above test: a case `FIELD_what` tests FIELD (the longest
    field its name starts with: format_version_other tests format_version, not format)."""
    out = set()
    for case in CASES:
        hits = [f for f in fields if case.startswith(f + "_")]
        if hits:
            out.add(max(hits, key=len))
    return out


def test_cases_cover_every_field_the_trainer_writes(trained, good):
    """Guards the table above by what the trainer actually writes (and this file's own map):
    every metadata field has a case, every field of the recorded config is listed as
    informational."""
    written = check_map(trained).metadata
    fields = set(written) | set(good[2]) | {"format_version"}
    assert {"memory_rows", "memory_dims", "format_version"} <= set(written)
    uncovered = sorted(fields - _case_fields(fields))
    assert uncovered == [], f"metadata fields without a case: {uncovered}"
    config = written["config"]
    recorded = set(config) | {f"{k}.{f}" for k, v in config.items() if isinstance(v, dict) for f in v}
    unlisted = sorted(recorded - INFORMATIONAL_CONFIG)
    assert unlisted == [], f"config fields neither informational nor checked: {unlisted}"


def test_config_and_summary_are_informational(trained, scene, tmp_path):
    """What INFORMATIONAL_CONFIG says: with `config` and `summary` emptied, the same map is
    described and localizes exactly as before."""
    from acesel_ros.core.localizer import Localizer
    from acesel_ros.data.ace_layout import read_ace_folder

    checked = check_map(trained)
    bare = tmp_path / "bare.acesel"
    save_map(bare, dict(checked.tensors), {**checked.metadata, "config": {}, "summary": {}})
    a, b = check_map(trained).info, check_map(bare).info
    assert {**vars(a), "path": "", "file_bytes": 0} == {**vars(b), "path": "", "file_bytes": 0}
    f = read_ace_folder(scene, "test")[0]
    r1, r2 = (Localizer(p, device="cpu", min_inliers=4).localize(f.load_image(), f.K) for p in (trained, bare))
    assert (r1.ok, r1.inliers, r1.head) == (r2.ok, r2.inliers, r2.head)
    if r1.ok:
        assert np.array_equal(r1.pose, r2.pose)


def test_malformed_encoder_identity_is_named(good, tmp_path):
    _, tensors, meta = good
    path = tmp_path / "sha.acesel"
    save_map(path, tensors, {**meta, "encoder_sha256": "XYZ"})
    with pytest.raises(MapFormatError) as e:
        check_map(path)  # no encoder to compare with: the field itself is checked
    _check_message(str(e.value), path, ["encoder_sha256 'XYZ'", "64 lowercase hex"])
