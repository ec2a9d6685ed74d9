"""site/cell_loader.py: cells load on the loader's thread, never the caller's; the newest request
says what loads next and what stays; the cap holds while a cell loads; a broken cell is set
aside; the loads and their times are counted."""
from __future__ import annotations

import threading
import time
from contextlib import closing

import pytest

from acesel_ros.core.errors import InputError
from acesel_ros.site.cell_loader import CellLoader


class Loads:
    """A load function that records its thread and can be held until released."""

    def __init__(self, seconds=0.0, broken=()):
        self.seconds, self.broken = seconds, set(broken)
        self.threads, self.order, self.gate = [], [], threading.Event()
        self.gate.set()

    def __call__(self, name):
        self.threads.append(threading.current_thread().name)
        self.order.append(name)
        self.gate.wait(10)
        time.sleep(self.seconds)
        if name in self.broken:
            raise InputError(f"cell {name}: map is damaged")
        return f"loc-{name}"


def _until(pred, timeout=5.0):
    end = time.monotonic() + timeout
    while not pred():
        assert time.monotonic() < end, "timed out"
        time.sleep(0.005)


def test_a_request_loads_on_the_loaders_thread_and_get_never_waits():
    loads = Loads(seconds=0.3)
    with closing(CellLoader(loads, capacity=2)) as loader:
        t0 = time.perf_counter()
        loader.request(["a"])
        assert loader.get("a") is None  # not loaded yet, and get did not wait for it
        assert time.perf_counter() - t0 < 0.1
        assert loader.stats().pending == ("a",)
        assert loader.wait("a") == "loc-a"
        assert loads.threads == ["cell-loader"] and loader.get("a") == "loc-a"
        s = loader.stats()
        assert s.loads == 1 and s.pending == () and 250 <= s.last_ms == s.max_ms < 2000


def test_the_newest_request_replaces_the_queue_and_the_cap_holds_while_loading():
    loads = Loads()
    loads.gate.clear()
    with closing(CellLoader(loads, capacity=2)) as loader:
        loader.request(["a", "b", "c"])  # at most the capacity: c is not asked for
        _until(lambda: loads.order == ["a"])
        loader.request(["d", "b"])  # a is loading; b and d wanted now, d first
        loads.gate.set()
        _until(lambda: loader.stats().pending == () and loader.stats().loads == 3)
        assert loads.order == ["a", "d", "b"]
        # d came when a and nothing else was loaded; b needed room: a went (not asked for now)
        assert loader.loaded() == ("d", "b") and loader.stats().evictions == 1
        loader.request(["d"])
        assert loader.wait("e") == "loc-e"  # room for e: b goes, d was asked for
        assert loader.loaded() == ("d", "e") and loader.stats().evictions == 2


def test_the_cap_includes_the_cell_being_loaded():
    held = []

    def load(name):  # `loader` is the one the `with` below binds
        held.append(len(loader.loaded()))
        return name

    with closing(CellLoader(load, capacity=2)) as loader:
        for name in "abcab":
            loader.wait(name)
        assert max(held) <= 1 and len(loader.loaded()) == 2


def test_a_broken_cell_is_set_aside_with_its_error_and_the_others_load():
    with closing(CellLoader(Loads(broken={"x"}), capacity=3)) as loader:
        assert loader.wait("x") is None
        assert loader.broken == {"x": "cell x: map is damaged"}
        loader.request(["x", "y"])  # a broken cell is not tried again
        assert loader.wait("y") == "loc-y" and loader.stats().loads == 1


def test_wait_gives_up_after_its_timeout_and_close_ends_the_thread():
    loads = Loads()
    loads.gate.clear()
    loader = CellLoader(loads, capacity=1)
    assert loader.wait("a", timeout=0.2) is None
    loads.gate.set()
    loader.close()
    assert not loader._thread.is_alive()
    assert loader.wait("b") is None  # closed: nothing loads


@pytest.mark.parametrize("exc", [RuntimeError("boom"), ValueError("bad")])
def test_an_unexpected_load_failure_breaks_the_cell_not_the_loader(exc):
    def load(name):
        if name == "bad":
            raise exc
        return name

    with closing(CellLoader(load, capacity=2)) as loader:
        assert loader.wait("bad") is None and type(exc).__name__ in loader.broken["bad"]
        assert loader.wait("good") == "good"


def test_an_eviction_trims_the_heap_without_a_garbage_collection(monkeypatch):
    """gc.collect holds the GIL while it walks every object (tens of ms beside torch), which
    would stall the queries' thread; the loader frees an evicted cell by dropping it."""
    import acesel_ros.core.memory as memory

    collects = []
    monkeypatch.setattr(memory.gc, "collect", lambda *a: collects.append(a) or 0)
    with closing(CellLoader(Loads(), capacity=1)) as loader:
        assert loader.wait("a") == "loc-a"
        assert loader.wait("b") == "loc-b"
        assert loader.stats().evictions == 1 and loader.loaded() == ("b",)
    assert collects == []
    memory.release_memory()  # the others (the node's cleanup) still collect
    assert len(collects) == 1
