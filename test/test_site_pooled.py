"""A cell's pooled retrieval vectors (site/pooled.py): the round trip, the retrieval fitted from
them without encoding a frame again (and to the same descriptors as encoding every frame), and
crafted files refused in one line naming the file."""
from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from acesel_ros.core import mapfile
from acesel_ros.core.encoder import CHANNELS, FastEncoder, load_encoder, save_encoder
from acesel_ros.core.errors import InputError
from acesel_ros.core.frames import Frame
from acesel_ros.site import describe as D
from acesel_ros.site import retrieval_file as F
from acesel_ros.site.pooled import pooled_path, read_pooled, write_pooled

K = np.array([[60.0, 0, 40], [0, 60, 32], [0, 0, 1]])
HEIGHT = 64


@pytest.fixture
def setup(tmp_path):
    rng = np.random.default_rng(3)
    frames = []
    for i in range(12):
        img = (rng.random((64, 80)) * 255).astype(np.uint8)
        pose = np.eye(4)
        pose[0, 3] = i
        frames.append(Frame(f"f{i}", K, pose, lambda im=img: im))
    enc = tmp_path / "enc.safetensors"
    torch.manual_seed(0)
    save_encoder(FastEncoder(), enc)
    encoder, sha = load_encoder(enc, "cpu")
    return frames, enc, encoder, sha


def test_pooled_path_sits_beside_the_map():
    assert pooled_path("site/cells/c007.acesel").as_posix() == "site/cells/c007.pooled.safetensors"


def test_round_trip_and_the_retrieval_from_them_encodes_nothing(setup, tmp_path, monkeypatch):
    frames, enc, encoder, sha = setup
    dev = torch.device("cpu")
    vectors = D.pool_frames(frames, encoder, dev, HEIGHT)
    assert vectors.shape == (12, CHANNELS)
    np.testing.assert_allclose(np.linalg.norm(vectors, axis=1), 1.0, atol=1e-5)
    path = tmp_path / "c000.pooled.safetensors"
    write_pooled(path, [f.name for f in frames[:7]], vectors[:7], sha, HEIGHT, D.GEM_P)
    write_pooled(tmp_path / "c001.pooled.safetensors", [f.name for f in frames[7:]], vectors[7:],
                 sha, HEIGHT, D.GEM_P)
    got = read_pooled(path, sha, HEIGHT, D.GEM_P)
    assert list(got) == [f"f{i}" for i in range(7)]
    np.testing.assert_array_equal(np.stack(list(got.values())), vectors[:7])
    got.update(read_pooled(tmp_path / "c001.pooled.safetensors", sha, HEIGHT, D.GEM_P))

    cells = [["a"]] * 6 + [["b"]] * 6
    scratch = F.write_retrieval(tmp_path / "scratch", frames, cells, enc, "cpu", HEIGHT)

    def no_encoding(*args, **kwargs):
        raise AssertionError("a frame was encoded again")

    monkeypatch.setattr(D, "encode_query", no_encoding)
    given = F.write_retrieval(tmp_path / "given", frames, cells, enc, "cpu", HEIGHT, pooled=got)
    a, _ = mapfile.load_tensors(scratch)
    b, _ = mapfile.load_tensors(given)
    for name in (F.DESCRIPTORS, F.MEAN, F.PROJECTION):
        np.testing.assert_allclose(b[name].float().numpy(), a[name].float().numpy(), atol=1e-3)
    with pytest.raises(AssertionError, match="encoded again"):  # one frame lacking: encoded
        F.write_retrieval(tmp_path / "part", frames, cells, enc, "cpu", HEIGHT,
                          pooled={k: v for k, v in got.items() if k != "f3"})


def _crafted(path, tensor=None, meta=None, extra=None):
    names = [f"f{i}" for i in range(3)]
    v = torch.zeros(3, CHANNELS)
    v[:, 0] = 1.0
    m = {"format": "acesel-pooled", "format_version": 1, "encoder_sha256": "a" * 64,
         "image_height": HEIGHT, "gem_p": 3.0, "frames": names}
    m.update(meta or {})
    t = {"pooled": v if tensor is None else tensor, **(extra or {})}
    mapfile.save_tensors(path, t, {"acesel": json.dumps(m)})
    return path


BAD = [
    ("sha", dict(meta={"encoder_sha256": "b" * 64}), "encoder_sha256 'bbbb"),
    ("height", dict(meta={"image_height": 96}), "image_height 96, expected 64"),
    ("gem", dict(meta={"gem_p": 2.0}), "gem_p 2.0, expected 3.0"),
    ("version", dict(meta={"format_version": 9}), "format_version 9, expected 1"),
    ("format", dict(meta={"format": "acesel-map"}), "not a pooled vectors file"),
    ("names", dict(meta={"frames": ["f0", "f0", "f1"]}), "frames must be 1..1000000 unique"),
    ("count", dict(meta={"frames": ["f0", "f1"]}), "tensor pooled is F32 [3, 512], expected F32 [2, 512]"),
    ("dtype", dict(tensor=torch.zeros(3, CHANNELS, dtype=torch.float16)), "tensor pooled is F16"),
    ("nan", dict(tensor=torch.full((3, CHANNELS), float("nan"))), "non-finite values"),
    ("length", dict(tensor=torch.ones(3, CHANNELS)), "holds a row of length 22.6, not unit length"),
    ("extra", dict(extra={"x": torch.zeros(1)}), "expected the one tensor 'pooled'"),
]


@pytest.mark.parametrize("case,change,message", BAD, ids=[b[0] for b in BAD])
def test_a_crafted_file_is_refused_in_one_line_naming_it(tmp_path, case, change, message):
    path = _crafted(tmp_path / f"{case}.pooled.safetensors", **change)
    with pytest.raises(InputError) as e:
        read_pooled(path, "a" * 64, HEIGHT, 3.0)
    text = str(e.value)
    assert "\n" not in text and text.startswith(f"pooled vectors file {path}: ")
    assert message in text, text


def test_the_good_crafted_file_reads_and_a_cut_one_is_refused(tmp_path):
    path = _crafted(tmp_path / "good.pooled.safetensors")
    assert sorted(read_pooled(path, "a" * 64, HEIGHT, 3.0)) == ["f0", "f1", "f2"]
    path.write_bytes(path.read_bytes()[:-10])
    with pytest.raises(InputError, match="truncated"):
        read_pooled(path, "a" * 64, HEIGHT, 3.0)
