"""Map file I/O (docs/reference.md, "Map file"): bit-exact round trip, refusal of bad files,
atomic saves."""
from __future__ import annotations

import json
import os
import pickle

import pytest
import torch
from safetensors.torch import save_file

from acesel_ros.core import mapfile
from acesel_ros.core.errors import InputError, MapFormatError
from acesel_ros.core.mapfile import (FORMAT_VERSION, load_map, load_tensors, save_map,
                                     save_tensors, weights_sha256)

ENC = "ab12cd34" + "0" * 56


def tensors():
    g = torch.Generator().manual_seed(0)
    half = torch.randn(64, 32, generator=g).half()
    half[0, :4] = torch.tensor([float("nan"), float("inf"), -0.0, 6.0e-8])  # odd fp16 values
    return {
        "head.w": half,
        "head.b": torch.randn(32, generator=g).half(),
        "centre": torch.tensor([1.5, -2.25, 3.0], dtype=torch.float64),
        "clusters": torch.randn(4, 3, generator=g),
        "bf": torch.randn(5, generator=g).to(torch.bfloat16),
        "count": torch.tensor([7], dtype=torch.int64),
        "flags": torch.tensor([True, False, True]),
    }


def meta():
    return {"encoder_sha256": ENC, "sampling": "attention_edge", "heads": 2,
            "scene_centre": [1.5, -2.25, 3.0], "training": {"epochs": 16, "lr": [5e-4, 5e-3]}}


def bits(t: torch.Tensor) -> bytes:
    return t.contiguous().reshape(-1).view(torch.uint8).numpy().tobytes()


def only_file(d, name):
    return sorted(os.listdir(d)) == [name]


def test_round_trip_is_bit_exact(tmp_path):
    p = tmp_path / "m.acesel"
    src = tensors()
    save_map(p, src, meta())
    assert only_file(tmp_path, "m.acesel")
    got, md = load_map(p, encoder_sha256=ENC)
    assert set(got) == set(src)
    for k in src:
        assert got[k].dtype == src[k].dtype and got[k].shape == src[k].shape, k
        assert bits(got[k]) == bits(src[k]), k
    assert md == {**meta(), "format_version": FORMAT_VERSION}
    assert load_map(p)[1] == md   # no encoder check when none is given
    # never a pickle: the file starts with the safetensors header length and JSON
    raw = p.read_bytes()
    assert raw[8:9] == b"{" and not raw.startswith(b"\x80")


def test_non_contiguous_and_shared_tensors_are_saved(tmp_path):
    base = torch.arange(12, dtype=torch.float32).reshape(3, 4)
    src = {"t": base.t(), "view": base[1], "base": base}
    save_map(tmp_path / "m.acesel", src, meta())
    got, _ = load_map(tmp_path / "m.acesel")
    for k in src:
        assert torch.equal(got[k], src[k]), k


def _expect(path, *words):
    with pytest.raises(MapFormatError) as e:
        load_map(path, encoder_sha256=ENC)
    msg = str(e.value)
    assert "\n" not in msg and str(path) in msg, msg
    for w in words:
        assert w in msg, msg
    return msg


def test_missing_file(tmp_path):
    _expect(tmp_path / "nope.acesel", "no such file")


def test_garbage_bytes(tmp_path):
    p = tmp_path / "garbage.acesel"
    p.write_bytes(os.urandom(4096))
    _expect(p, "not a safetensors file")
    p.write_bytes(b"abc")
    _expect(p, "too short")
    # a pickle (what torch.save writes) is refused, never unpickled
    p.write_bytes(pickle.dumps({"w": [1, 2, 3]}))
    _expect(p, "not a safetensors file")


def test_corrupt_json_header(tmp_path):
    p = tmp_path / "hdr.acesel"
    body = b"{not json at all}"
    p.write_bytes(len(body).to_bytes(8, "little") + body)
    _expect(p, "corrupt header")


def test_truncated_at_half(tmp_path):
    p = tmp_path / "half.acesel"
    save_map(p, tensors(), meta())
    raw = p.read_bytes()
    p.write_bytes(raw[: len(raw) // 2])
    _expect(p, "truncated")
    p.write_bytes(raw[:-1])
    _expect(p, "truncated")


def test_safetensors_without_metadata(tmp_path):
    p = tmp_path / "plain.safetensors"
    save_file({"x": torch.zeros(3)}, str(p))
    _expect(p, "no 'acesel' metadata")
    save_file({"x": torch.zeros(3)}, str(p), metadata={"acesel": "{oops"})
    _expect(p, "not valid JSON")
    save_file({"x": torch.zeros(3)}, str(p), metadata={"acesel": "[1, 2]"})
    _expect(p, "not a JSON object")
    save_file({"x": torch.zeros(3)}, str(p),
              metadata={"acesel": json.dumps({"format_version": FORMAT_VERSION})})
    _expect(p, "encoder_sha256")


def test_wrong_version(tmp_path):
    p = tmp_path / "v2.acesel"
    md = {**meta(), "format_version": FORMAT_VERSION + 1}
    save_file({"x": torch.zeros(3)}, str(p), metadata={"acesel": json.dumps(md)})
    _expect(p, f"version {FORMAT_VERSION + 1}", f"reads version {FORMAT_VERSION}")


def test_foreign_encoder(tmp_path):
    p = tmp_path / "m.acesel"
    save_map(p, tensors(), meta())
    other = "ef56ab78" + "1" * 56
    with pytest.raises(MapFormatError) as e:
        load_map(p, encoder_sha256=other)
    msg = str(e.value)
    assert str(p) in msg and "ab12cd34…" in msg and "ef56ab78…" in msg
    assert "pass the encoder that made it" in msg and "\n" not in msg


def _no_leftovers(d, expected=()):
    return sorted(os.listdir(d)) == sorted(expected)


def test_failed_save_leaves_nothing(tmp_path):
    p = tmp_path / "m.acesel"
    with pytest.raises(TypeError):
        save_map(p, tensors(), {**meta(), "bad": object()})          # not JSON
    with pytest.raises(ValueError):
        save_map(p, tensors(), {**meta(), "nan": float("nan")})      # not strict JSON
    with pytest.raises(ValueError):
        save_map(p, tensors(), {"sampling": "random"})                # no encoder identity
    with pytest.raises(TypeError):
        save_map(p, {"x": [1.0, 2.0]}, meta())                        # not a tensor
    assert _no_leftovers(tmp_path)


def test_failed_write_removes_temp_and_keeps_old_file(tmp_path, monkeypatch):
    p = tmp_path / "m.acesel"
    save_map(p, {"x": torch.ones(2)}, meta())
    before = p.read_bytes()

    def boom(fd):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(mapfile.os, "fsync", boom)
    with pytest.raises(OSError):
        save_map(p, tensors(), meta())
    assert _no_leftovers(tmp_path, ["m.acesel"]) and p.read_bytes() == before
    monkeypatch.undo()

    def interrupted(src, dst):
        raise KeyboardInterrupt

    monkeypatch.setattr(mapfile.os, "replace", interrupted)
    with pytest.raises(KeyboardInterrupt):
        save_map(tmp_path / "new.acesel", tensors(), meta())
    assert _no_leftovers(tmp_path, ["m.acesel"])


def test_save_into_new_directory_and_onto_directory(tmp_path):
    p = tmp_path / "maps" / "sub" / "m.acesel"
    save_map(p, {"x": torch.ones(2)}, meta())
    assert load_map(p)[1]["encoder_sha256"] == ENC
    with pytest.raises(InputError, match="is a directory"):
        save_map(tmp_path / "maps", {"x": torch.ones(2)}, meta())


def test_weights_sha256():
    a = tensors()
    h = weights_sha256(a)
    assert len(h) == 64 and int(h, 16) >= 0
    assert weights_sha256(dict(reversed(list(a.items())))) == h          # order-free
    b = dict(a)
    b["clusters"] = a["clusters"].t().contiguous().t()                     # layout-free
    assert weights_sha256(b) == h
    changes = [
        {**a, "clusters": a["clusters"].clone().index_put_((torch.tensor([0]), torch.tensor([0])),
                                                            torch.tensor(9.0))},  # a value
        {**a, "clusters": a["clusters"].double()},                           # a dtype
        {**a, "clusters": a["clusters"].reshape(3, 4)},                      # a shape
        {("clusters2" if k == "clusters" else k): v for k, v in a.items()},  # a name
        {k: v for k, v in a.items() if k != "count"},                        # a tensor less
    ]
    hashes = {weights_sha256(c) for c in changes}
    assert h not in hashes and len(hashes) == len(changes)
    # name/dtype/shape boundaries are unambiguous
    assert (weights_sha256({"a": torch.zeros(2, dtype=torch.uint8)})
            != weights_sha256({"a": torch.zeros(1, dtype=torch.int16)}))


def test_generic_tensors_helpers(tmp_path):
    p = tmp_path / "enc.safetensors"
    src = tensors()
    save_tensors(p, src, {"source": "test"})
    got, md = load_tensors(p)
    assert md == {"source": "test"} and weights_sha256(got) == weights_sha256(src)
    p.write_bytes(b"\x00" * 3)
    with pytest.raises(InputError) as e:
        load_tensors(p)
    assert not isinstance(e.value, MapFormatError) and str(p) in str(e.value)
    with pytest.raises(TypeError):
        save_tensors(tmp_path / "x.safetensors", src, {"n": 3})
    assert _no_leftovers(tmp_path, ["enc.safetensors"])
