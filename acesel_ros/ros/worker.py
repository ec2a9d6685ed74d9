"""Inference off the executor thread: a one-slot mailbox (newest frame wins) and one worker
thread that drains it no faster than a rate limit. Pure Python (no rclpy)."""
from __future__ import annotations

import threading
import time
from typing import Any, Callable, Optional


class LatestSlot:
    """Holds at most one item; put() replaces (and counts) an item nobody took yet."""

    def __init__(self):
        self._cond = threading.Condition()
        self._item: Any = None
        self._full = False
        self._closed = False
        self.replaced = 0

    def put(self, item) -> bool:
        """Store item; True if it replaced an untaken one (that one is dropped)."""
        with self._cond:
            replaced = self._full
            if replaced:
                self.replaced += 1
            self._item, self._full = item, True
            self._cond.notify()
            return replaced

    def take(self, timeout: Optional[float] = None):
        """The item, or None after timeout or once closed."""
        with self._cond:
            if not self._cond.wait_for(lambda: self._full or self._closed, timeout):
                return None
            if not self._full:
                return None
            item, self._item, self._full = self._item, None, False
            return item

    def close(self) -> None:
        with self._cond:
            self._closed = True
            self._cond.notify_all()


class InferenceWorker:
    """Runs `process(item)` on one thread for the newest submitted item.

    At most `max_rate_hz` items are started per second (0 = no limit): after an item the
    worker waits out the rest of 1/max_rate_hz, then takes the newest item. Items submitted
    while it is busy or waiting replace each other in a one-slot mailbox; each replaced item
    counts in `dropped`. Exceptions from `process` go to `on_error(exc)`.
    """

    def __init__(self, process: Callable[[Any], None], max_rate_hz: float = 0.0,
                 on_error: Optional[Callable[[Exception], None]] = None,
                 name: str = "acesel-inference"):
        self._process = process
        self._on_error = on_error
        self.max_rate_hz = float(max_rate_hz)
        self._slot = LatestSlot()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name=name, daemon=True)
        self.busy = False

    @property
    def dropped(self) -> int:
        return self._slot.replaced

    def start(self) -> None:
        self._thread.start()

    def submit(self, item) -> bool:
        """Hand over an item without blocking; True if it replaced (dropped) an older one."""
        return self._slot.put(item)

    def stop(self, timeout: float = 2.0) -> bool:
        """Ask the thread to end; True if it ended within timeout (a running process() call
        cannot be interrupted; the thread is a daemon, so it never holds up exit)."""
        self._stop.set()
        self._slot.close()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(timeout)
        return not self._thread.is_alive()

    def _loop(self) -> None:
        while not self._stop.is_set():
            item = self._slot.take(timeout=0.5)
            if item is None:
                continue
            started = time.monotonic()
            self.busy = True
            try:
                self._process(item)
            except Exception as exc:  # noqa: BLE001 - the worker must survive
                if self._on_error is not None:
                    self._on_error(exc)
            finally:
                self.busy = False
            rate = self.max_rate_hz
            if rate > 0:
                wait = started + 1.0 / rate - time.monotonic()
                if wait > 0:
                    self._stop.wait(wait)
