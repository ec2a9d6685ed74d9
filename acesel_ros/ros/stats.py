"""Thread-safe counters of the localizer node, summarised per diagnostics window.
Pure Python (no rclpy)."""
from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field
from typing import NamedTuple

OK, WARN, ERROR = 0, 1, 2  # same values as diagnostic_msgs/DiagnosticStatus levels


class WindowReport(NamedTuple):
    """One diagnostics window: a level (OK, WARN, ERROR), a one-line message and the
    key/value pairs."""
    level: int
    message: str
    values: list[tuple[str, str]]


@dataclass
class _Window:
    received: int = 0
    processed: int = 0
    published: int = 0
    rejected: int = 0
    errors: int = 0
    latency_ms: list = field(default_factory=list)
    inference_ms: list = field(default_factory=list)


class NodeStats:
    """Counts images received, localized, published, rejected (bad input), failed
    (localizer errors) and dropped (stale, replaced in the mailbox)."""

    def __init__(self, clock=time.monotonic):
        self._lock = threading.Lock()
        self._clock = clock
        self._win = _Window()
        self._win_start = clock()
        self.totals = {"received": 0, "processed": 0, "published": 0, "rejected": 0,
                       "errors": 0}
        self.last_inliers = -1
        self.last_error = ""
        self.last_error_time = None

    def _add(self, key: str) -> None:
        self.totals[key] += 1
        setattr(self._win, key, getattr(self._win, key) + 1)

    def received(self) -> None:
        with self._lock:
            self._add("received")

    def rejected(self, reason: str) -> None:
        with self._lock:
            self._add("rejected")
            self.last_error, self.last_error_time = reason, self._clock()

    def error(self, reason: str) -> None:
        with self._lock:
            self._add("errors")
            self.last_error, self.last_error_time = reason, self._clock()

    def processed(self, inliers: int, inference_ms: float) -> None:
        with self._lock:
            self._add("processed")
            self.last_inliers = int(inliers)
            self._win.inference_ms.append(float(inference_ms))

    def published(self, latency_ms: float) -> None:
        with self._lock:
            self._add("published")
            self._win.latency_ms.append(float(latency_ms))

    def window(self, dropped_total: int) -> WindowReport:
        """The window since the last call; starts the next one."""
        with self._lock:
            now = self._clock()
            dt = max(now - self._win_start, 1e-6)
            w, self._win, self._win_start = self._win, _Window(), now
            totals = dict(self.totals)
            last_error, inliers = self.last_error, self.last_inliers

        def mean(xs):
            return f"{sum(xs) / len(xs):.1f}" if xs else "n/a"

        def peak(xs):
            return f"{max(xs):.1f}" if xs else "n/a"

        values = [
            ("input_rate_hz", f"{w.received / dt:.2f}"),
            ("localized_rate_hz", f"{w.processed / dt:.2f}"),
            ("published_rate_hz", f"{w.published / dt:.2f}"),
            ("latency_ms_mean", mean(w.latency_ms)),
            ("latency_ms_max", peak(w.latency_ms)),
            ("inference_ms_mean", mean(w.inference_ms)),
            ("last_inliers", str(inliers) if inliers >= 0 else "n/a"),
            ("images_received", str(totals["received"])),
            ("images_localized", str(totals["processed"])),
            ("poses_published", str(totals["published"])),
            ("dropped_stale", str(dropped_total)),
            ("rejected_input", str(totals["rejected"])),
            ("localizer_errors", str(totals["errors"])),
            ("last_error", last_error),
        ]
        if w.errors:
            level, msg = ERROR, f"localizer failed on {w.errors} image(s): {last_error}"
        elif w.received == 0:
            level, msg = WARN, "no images received"
        elif w.published:
            level, msg = OK, f"localized {w.published} image(s), last {inliers} inliers"
        elif w.rejected:
            level, msg = WARN, f"input rejected: {last_error}"
        elif w.processed:
            level, msg = WARN, f"not confident (last {inliers} inliers)"
        else:
            level, msg = OK, "waiting for the first result"
        return WindowReport(level, msg, values)
