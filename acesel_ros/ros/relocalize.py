"""Relocalization requests (`~/relocalize`) waiting for the next pose that passes the gate.

A service callback opens a request and waits on it as a coroutine (`wait_async`: the executor
goes on spinning between its looks, on its one thread); the inference worker answers every
open request once a pose from an image received after the request passed the gate. Pure
Python (no rclpy)."""
from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from typing import Optional


@dataclass(frozen=True)
class Answer:
    success: bool
    message: str
    inliers: int = -1


class _Request:
    def __init__(self, since: float):
        self.since = since
        self.done = threading.Event()
        self.answer: Optional[Answer] = None


class _NextSpin:
    """Awaitable that suspends a coroutine until the executor resumes its task."""

    def __await__(self):
        yield


class RelocalizeRequests:
    def __init__(self, clock=time.monotonic):
        self._clock = clock
        self._lock = threading.Lock()
        self._open: list[_Request] = []

    def open(self) -> _Request:
        """A request for a pose from an image received from now on."""
        req = _Request(self._clock())
        with self._lock:
            self._open.append(req)
        return req

    def wanted(self, received: float) -> bool:
        """True if an open request would take a pose from an image received at `received`."""
        with self._lock:
            return any(r.since <= received for r in self._open)

    def answer(self, received: float, answer: Answer) -> int:
        """Answer (and close) every open request made before `received`; how many."""
        with self._lock:
            done = [r for r in self._open if r.since <= received]
            self._open = [r for r in self._open if r.since > received]
        for r in done:
            r.answer = answer
            r.done.set()
        return len(done)

    def cancel_all(self, message: str) -> int:
        """Answer every open request with a failure (e.g. the node was deactivated)."""
        with self._lock:
            done, self._open = self._open, []
        for r in done:
            r.answer = Answer(False, message)
            r.done.set()
        return len(done)

    async def wait_async(self, req: _Request, timeout: float) -> Optional[Answer]:
        """`wait` for a coroutine callback: between looks it gives the executor back (a bare
        yield; rclpy resumes a pending task at each of its wake-ups, at least every spin
        timeout), so the node's other callbacks run meanwhile."""
        deadline = self._clock() + timeout
        while not req.done.is_set() and self._clock() < deadline:
            await _NextSpin()
        return self.wait(req, 0.0)

    def wait(self, req: _Request, timeout: float) -> Optional[Answer]:
        """The answer, or None after `timeout` seconds (the request is then closed)."""
        if not req.done.wait(timeout):
            with self._lock:
                if req in self._open:
                    self._open.remove(req)
        return req.answer
