"""Log throttling of the localizer node: each kind of message at most once per period, with a
count of the repeats it held back. Pure Python (no rclpy)."""
from __future__ import annotations

import re
import threading
import time
from typing import Callable, Optional

PERIOD_S = 5.0
_NUMBER = re.compile(r"[-+.\d]+")


def message_kind(text: str) -> str:
    """What two messages of the same kind share: the text with every number replaced."""
    return _NUMBER.sub("#", text)


class LogThrottle:
    """`admit(text)` answers the line to log now, or None while a message of the same kind
    was logged less than `period_s` ago (that repeat is counted and named on the next line
    let through). Thread-safe: the executor and the inference thread both report."""

    def __init__(self, period_s: float = PERIOD_S, clock: Callable[[], float] = time.monotonic):
        self.period_s = period_s
        self._clock = clock
        self._lock = threading.Lock()
        self._last: dict[str, float] = {}
        self._held: dict[str, int] = {}

    def admit(self, text: str) -> Optional[str]:
        kind = message_kind(text)
        with self._lock:
            now = self._clock()
            last = self._last.get(kind)
            if last is not None and now - last < self.period_s:
                self._held[kind] = self._held.get(kind, 0) + 1
                return None
            n = self._held.pop(kind, 0)
            self._last[kind] = now
        return text + (f" ({n} more since the last report)" if n else "")
