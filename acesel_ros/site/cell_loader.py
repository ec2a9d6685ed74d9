"""A site's cell maps, loaded on a thread of their own.

Loading a cell (its map file through the map checks, its heads and scene memory onto the
device, the memory's faiss index built) takes from tens of milliseconds to seconds, so it never
runs on the thread that answers queries: a query asks for the cells it wants (`request`) and
runs on those already loaded (`get`), or waits for one (`wait`) where the caller wants the
best cell whatever the latency (evaluation, the command line). The loaded cells form a
least-recently-used set of at most `capacity`, the one loading included (room is made before
a load); the cells of the newest request are kept when another must go. A cell whose load fails is set aside with its one-line error (`broken`).
"""
from __future__ import annotations

import threading
import time
from collections import OrderedDict
from dataclasses import dataclass
from typing import Any, Callable, Optional, Sequence

from ..core.errors import InputError
from ..core.memory import release_memory


@dataclass(frozen=True)
class LoadStats:
    """The loader's counts: loads done, evictions, the last and longest load (ms), the cells
    waiting to load."""
    loads: int
    evictions: int
    last_ms: float
    max_ms: float
    total_ms: float
    pending: tuple[str, ...]


class CellLoader:
    """`load(name)` makes a cell's localizer (InputError: the cell is broken); it runs on the
    loader's thread only."""

    def __init__(self, load: Callable[[str], Any], capacity: int):
        self._load, self.capacity = load, int(capacity)
        self._loaded: "OrderedDict[str, Any]" = OrderedDict()
        self._queue: list[str] = []
        self._keep: set[str] = set()
        self._loading: Optional[str] = None
        self.broken: dict[str, str] = {}
        self._cv = threading.Condition()
        self._closed = False
        self.loads = self.evictions = 0
        self.last_ms = self.max_ms = self.total_ms = 0.0
        self._thread = threading.Thread(target=self._run, name="cell-loader", daemon=True)
        self._thread.start()

    # ----- the query thread's side -----
    def get(self, name: str):
        """The cell's localizer if loaded (now the most recently used), else None."""
        with self._cv:
            loc = self._loaded.get(name)
            if loc is not None:
                self._loaded.move_to_end(name)
            return loc

    def request(self, names: Sequence[str]) -> None:
        """Load these cells, in this order, ahead of anything asked before (which is dropped:
        the newest request says what is wanted); they are kept over the others."""
        with self._cv:
            wanted = list(dict.fromkeys(names))[:self.capacity]
            self._keep = set(wanted)
            self._queue = [n for n in wanted if n not in self._loaded and n not in self.broken
                           and n != self._loading]
            self._cv.notify_all()

    def wait(self, name: str, timeout: Optional[float] = None):
        """The cell's localizer, loading it first (ahead of the queue) if needed; None for a
        broken cell or after `timeout` seconds."""
        deadline = None if timeout is None else time.monotonic() + timeout
        with self._cv:
            while True:
                if name in self._loaded:
                    self._loaded.move_to_end(name)
                    return self._loaded[name]
                if name in self.broken or self._closed:
                    return None
                if name != self._loading and (not self._queue or self._queue[0] != name):
                    self._queue = [name] + [n for n in self._queue if n != name]
                    self._keep.add(name)
                    self._cv.notify_all()
                left = None if deadline is None else deadline - time.monotonic()
                if left is not None and left <= 0:
                    return None
                self._cv.wait(left)

    def loaded(self) -> tuple[str, ...]:
        """The loaded cells, least recently used first."""
        with self._cv:
            return tuple(self._loaded)

    def stats(self) -> LoadStats:
        with self._cv:
            pending = ((self._loading,) if self._loading else ()) + tuple(self._queue)
            return LoadStats(self.loads, self.evictions, round(self.last_ms, 1),
                             round(self.max_ms, 1), round(self.total_ms, 1), pending)

    def close(self) -> None:
        with self._cv:
            self._closed = True
            self._queue = []
            self._cv.notify_all()
        if threading.current_thread() is not self._thread:  # (a site dropped mid-load ends here)
            self._thread.join(timeout=10)

    # ----- the loader's thread -----
    def _run(self) -> None:
        while True:
            with self._cv:
                while not self._queue and not self._closed:
                    self._cv.wait()
                if self._closed:
                    return
                name = self._loading = self._queue.pop(0)
                evicted = False
                while len(self._loaded) >= self.capacity:  # room first: the cap holds throughout
                    victim = next((n for n in self._loaded if n not in self._keep),
                                  next(iter(self._loaded)))
                    del self._loaded[victim]
                    self.evictions += 1
                    evicted = True
            if evicted:  # without gc.collect, which would stall the queries' thread on the GIL
                release_memory(collect=False)
            t0 = time.perf_counter()
            try:
                loc, error = self._load(name), ""
            except InputError as exc:
                loc, error = None, str(exc)
            except Exception as exc:  # noqa: BLE001 - a cell that cannot load must not end the loader
                loc, error = None, f"{type(exc).__name__}: {exc}"
            ms = 1e3 * (time.perf_counter() - t0)
            with self._cv:
                self._loading = None
                if loc is None:
                    self.broken[name] = error
                else:
                    self._loaded[name] = loc
                    self.loads += 1
                    self.last_ms, self.max_ms = ms, max(self.max_ms, ms)
                    self.total_ms += ms
                self._cv.notify_all()
