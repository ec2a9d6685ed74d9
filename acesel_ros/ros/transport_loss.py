"""Images lost before they reach the node, estimated from `camera_info`. Pure Python (no rclpy).

A camera driver publishes one small camera_info with every image, under the same stamp. A
camera_info is rarely lost; a large image, over best-effort DDS, often is (one lost UDP
fragment drops the sample). So each camera_info stamp that no image matched within `grace_s`
counts as an image lost in transport. Where the stamps never pair (a driver that stamps the
two differently, or a camera_info republished at its own rate), the estimate falls back to the
difference of the counts, and to nothing where images outnumber camera_infos.

`check()` (called about once a second) settles the stamps older than `grace_s` and answers a
LossReport for the last `window_s` seconds.
"""
from __future__ import annotations

import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Callable

WARN_FRACTION = 0.1  # warn when more than this share of the window's frames is lost
MIN_FRAMES = 5  # ... among at least this many camera_infos


@dataclass(frozen=True)
class LossReport:
    info_rate_hz: float  # camera_info messages per second over the window
    image_rate_hz: float  # images per second over the window
    lost_total: int  # images lost in transport since the monitor started (an estimate)
    lost_fraction: float  # share of the window's frames lost (0 when unknown)
    paired: bool  # True when stamps pair images with camera_infos (else: counts)

    @property
    def lossy(self) -> bool:
        return self.lost_fraction > WARN_FRACTION


class TransportLoss:
    def __init__(self, window_s: float = 5.0, grace_s: float = 1.0,
                 clock: Callable[[], float] = time.monotonic, max_pending: int = 2000):
        self.window_s, self.grace_s = window_s, grace_s
        self._clock = clock
        self._lock = threading.Lock()
        self._pending: deque = deque(maxlen=max_pending)  # (arrival, stamp_ns) of camera_info
        self._image_stamps: dict[int, float] = {}  # stamp_ns -> arrival
        self._infos: deque = deque()  # arrival times, within window
        self._images: deque = deque()
        self._settled: deque = deque()  # (arrival, lost: bool) of settled camera_infos
        self._matched = 0  # camera_infos an image paired, ever
        self._lost_paired = 0
        self._info_total = 0
        self._image_total = 0
        self._start = clock()

    def on_info(self, stamp_ns: int) -> None:
        with self._lock:
            now = self._clock()
            self._info_total += 1
            self._infos.append(now)
            self._pending.append((now, stamp_ns))

    def on_image(self, stamp_ns: int) -> None:
        with self._lock:
            now = self._clock()
            self._image_total += 1
            self._images.append(now)
            self._image_stamps[stamp_ns] = now

    def check(self) -> LossReport:
        with self._lock:
            now = self._clock()
            while self._pending and now - self._pending[0][0] >= self.grace_s:
                _, stamp = self._pending.popleft()
                lost = stamp not in self._image_stamps
                self._matched += not lost
                self._lost_paired += lost
                self._settled.append((now, lost))
            for q in (self._infos, self._images):
                while q and now - q[0] > self.window_s:
                    q.popleft()
            while self._settled and now - self._settled[0][0] > self.window_s:
                self._settled.popleft()
            old = now - self.window_s - self.grace_s
            self._image_stamps = {s: t for s, t in self._image_stamps.items() if t >= old}
            infos, images = len(self._infos), len(self._images)
            span = max(min(self.window_s, now - self._start), 1e-6)
            paired = self._matched > 0
            if paired:
                lost_total = self._lost_paired
                settled = len(self._settled)
                window_lost = sum(lost for _, lost in self._settled)
                fraction = window_lost / settled if settled >= MIN_FRAMES else 0.0
            else:
                lost_total = max(0, self._info_total - self._image_total)
                fraction = (max(0, infos - images) / infos) if infos >= MIN_FRAMES else 0.0
        return LossReport(infos / span, images / span, int(lost_total), float(fraction), paired)
