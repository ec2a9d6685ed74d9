"""Re-reading single messages from a bag on demand: where a message lives (MsgRef) and the
store that fetches it (one open reader per process, reopened after a fork)."""
from __future__ import annotations

import os
import threading
from dataclasses import dataclass
from pathlib import Path

from ...core.errors import InputError
from .source import guard, open_reader


@dataclass(frozen=True)
class MsgRef:
    """Where one message lives: topic, connection id, log time and rank among equal times."""

    topic: str
    conn_id: int
    log_ns: int
    rank: int
    msgtype: str

    @property
    def compressed(self) -> bool:
        return self.msgtype.endswith("CompressedImage")


class BagMessageStore:
    """Re-reads single messages from a bag on demand; pickles as its path."""

    def __init__(self, path, reader=None):
        self.path = Path(path)
        self._reader = reader
        self._pid = os.getpid() if reader is not None else None
        self._lock = threading.Lock()

    def _get_reader(self):
        if self._reader is None or self._pid != os.getpid():
            self._reader = open_reader(self.path)  # after fork: never reuse the parent's
            self._pid = os.getpid()
        return self._reader

    def message(self, ref: MsgRef):
        with self._lock:
            reader = self._get_reader()
            conns = [c for c in reader.connections if c.topic == ref.topic and c.id == ref.conn_id]
            with guard(self.path, f"cannot re-read {ref.topic} at {ref.log_ns} ns"):
                seen = 0
                for _c, _t, raw in reader.messages(conns, start=ref.log_ns, stop=ref.log_ns + 1):
                    if seen == ref.rank:
                        return reader.deserialize(raw, ref.msgtype)
                    seen += 1
        raise InputError(f"{self.path}: message {ref.topic} at {ref.log_ns} ns is gone; "
                         "was the bag changed?")

    def close(self) -> None:
        with self._lock:
            if self._reader is not None and self._pid == os.getpid():
                try:
                    self._reader.close()
                except Exception:
                    pass
            self._reader = None

    def __getstate__(self):
        return {"path": self.path}

    def __setstate__(self, state):
        self.__init__(state["path"])
