"""The scene memory's index (faiss IVFFlat, `SceneMemory.search_index`): it agrees with the exact
search, it is built from the stored keys alone (a map's tensors round-trip and search the same),
and the exact search takes over where faiss is missing, the memory is small or the features
are on another device than the CPU."""
from __future__ import annotations

import sys

import faiss
import numpy as np
import pytest
import torch

from acesel_ros.core import scene_memory
from acesel_ros.core.scene_memory import KEY_SCALE, PREFIX, SceneMemory


def unit_int8(x: torch.Tensor) -> torch.Tensor:
    return (torch.nn.functional.normalize(x, dim=1) * KEY_SCALE).round().clamp(-127, 127).to(torch.int8)


@pytest.fixture(scope="module")
def planted():
    """A memory of 10 000 keys in 200 clusters (32 dimensions, identity whitening: features are
    keys), and noisy copies of 1000 of its rows as queries."""
    g = torch.Generator().manual_seed(0)
    centres = torch.randn(200, 32, generator=g)
    rows = centres[torch.randint(0, 200, (10_000,), generator=g)] + 0.5 * torch.randn(10_000, 32, generator=g)
    keys = unit_int8(rows)
    mem = SceneMemory(torch.zeros(32), torch.eye(32), keys, torch.randn(10_000, 3, generator=g))
    q = keys[:1000].float() / KEY_SCALE + 0.12 * torch.randn(1000, 32, generator=g)
    return mem, q


def test_indexed_search_agrees_with_exact_search(planted, monkeypatch):
    mem, q = planted
    monkeypatch.setattr(scene_memory, "INDEX_MIN_ROWS", 1000)
    exact = mem.exact_nearest(q)
    got = mem.nearest(q)
    assert isinstance(mem.search_index(), faiss.IndexIVFFlat)  # the index did answer
    assert mem.search_index().nlist == round(scene_memory.IVF_LISTS_PER_ROOT * np.sqrt(10_000))
    kt = mem.keys.float() / KEY_SCALE
    qk = mem.query_keys(q)
    best, sim = (qk * kt[exact]).sum(1), (qk * kt[got]).sum(1)
    recall = float(((got == exact) | (sim >= best - 1e-6)).float().mean())
    assert recall >= 0.99  # 1.0 at NPROBE 16; 4 probed lists give 0.98, 1 list 0.91, a random row ~0
    assert float((best - sim).mean()) < 0.001  # 0.003 at 4 probed lists
    assert float((exact == torch.arange(1000)).float().mean()) > 0.5  # the noise is not trivial
    assert torch.equal(mem.lookup(q), mem.coords[got])


def test_queries_that_are_stored_keys_find_their_rows(monkeypatch):
    """Keys read back as features (identity whitening) find exactly their own rows, as the exact
    search does."""
    g = torch.Generator().manual_seed(3)
    keys = unit_int8(torch.randn(4000, 16, generator=g))
    mem = SceneMemory(torch.zeros(16), torch.eye(16), keys, torch.randn(4000, 3, generator=g))
    monkeypatch.setattr(scene_memory, "INDEX_MIN_ROWS", 1000)
    q = keys.float() / KEY_SCALE
    got = mem.nearest(q)
    assert mem.search_index() is not None
    assert torch.equal(got, torch.arange(4000))
    assert torch.equal(got, mem.exact_nearest(q))


def test_map_tensors_round_trip_and_search_the_same(planted, monkeypatch):
    mem, q = planted
    monkeypatch.setattr(scene_memory, "INDEX_MIN_ROWS", 1000)
    t = mem.tensors()
    assert set(t) == {PREFIX + k for k in ("mean", "proj", "keys", "coords")}  # no index bytes
    back = SceneMemory.from_tensors({k: v.clone() for k, v in t.items()})
    assert back._index is None  # nothing built until the first search
    assert torch.equal(back.nearest(q), mem.nearest(q))  # the index is rebuilt from the keys alone
    assert torch.equal(back.lookup(q), mem.lookup(q))


def test_small_memories_search_exactly(planted):
    mem, q = planted  # 10 000 rows, under INDEX_MIN_ROWS
    small = SceneMemory(mem.mean, mem.proj, mem.keys, mem.coords)
    assert small.rows < scene_memory.INDEX_MIN_ROWS
    assert torch.equal(small.nearest(q[:500]), small.exact_nearest(q[:500]))
    assert small._index is None  # no index was built


def test_without_faiss_the_search_is_exact(planted, monkeypatch):
    mem, q = planted
    monkeypatch.setattr(scene_memory, "INDEX_MIN_ROWS", 1000)
    monkeypatch.setitem(sys.modules, "faiss", None)  # import faiss -> ImportError
    bare = SceneMemory(mem.mean, mem.proj, mem.keys, mem.coords)
    assert bare.search_index() is None
    assert torch.equal(bare.nearest(q[:500]), bare.exact_nearest(q[:500]))


def test_features_off_the_cpu_search_exactly(planted, monkeypatch):
    """Features on another device (here "meta", standing for CUDA) never reach the index."""
    mem, q = planted
    monkeypatch.setattr(scene_memory, "INDEX_MIN_ROWS", 1000)
    m = SceneMemory(mem.mean, mem.proj, mem.keys, mem.coords)
    calls = []
    monkeypatch.setattr(m, "exact_nearest", lambda feats, chunk=256: calls.append(feats.device.type) or "exact")
    assert m.nearest(q[:10].to("meta")) == "exact" and calls == ["meta"]
    assert m._index is None


def test_prepare_builds_the_search_a_first_query_would(planted, monkeypatch):
    """The localizer prepares a loaded map's memory: the index (or, below the index's size or
    off the CPU, the exact search's keys) exists before the first query, which reuses it."""
    mem, q = planted
    monkeypatch.setattr(scene_memory, "INDEX_MIN_ROWS", 1000)
    fresh = SceneMemory(mem.mean, mem.proj, mem.keys, mem.coords)
    fresh.prepare("cpu")
    index = fresh._index
    assert isinstance(index, faiss.IndexIVFFlat) and fresh._keys_t is None
    fresh.nearest(q[:10])
    assert fresh._index is index  # not rebuilt
    monkeypatch.setattr(scene_memory, "INDEX_MIN_ROWS", 20_000)
    small = SceneMemory(mem.mean, mem.proj, mem.keys, mem.coords)
    small.prepare("cpu")
    assert small._index is None and small._keys_t is not None
