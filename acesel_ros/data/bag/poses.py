"""The pose source of a read (a pose topic's track, or the TF chain between two frames) as one
lookup: image stamp -> 4x4 pose, interpolated (linear translation, SLERP rotation) between the
two neighbouring samples, both within the maximum gap, else None."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import numpy as np

from ...core.errors import InputError
from .options import BagSource
from .scan import Scan
from .tf_buffer import TFError


@dataclass(frozen=True)
class TimeRange:
    start_ns: int
    end_ns: int

    def __str__(self) -> str:
        return f"[{self.start_ns / 1e9:.3f}, {self.end_ns / 1e9:.3f}] s"

    def overlaps(self, other: "TimeRange") -> bool:
        return not (self.end_ns < other.start_ns or self.start_ns > other.end_ns)


def format_range(r: Optional[TimeRange]) -> str:
    return "none" if r is None else str(r)


@dataclass(frozen=True)
class PoseLookup:
    """Poses from a topic (`scan.track`) or from TF (`tf_parent` -> `tf_child`)."""

    scan: Scan
    description: str
    time_range: Optional[TimeRange]
    tf_parent: Optional[str] = None
    tf_child: Optional[str] = None

    def at(self, t_ns: int, max_gap_ns: int) -> Optional[np.ndarray]:
        if self.tf_parent is None:
            return self.scan.track.at(t_ns, max_gap_ns)
        return self.scan.tf.lookup(self.tf_parent, self.tf_child, t_ns, max_gap_ns)


def _range(r) -> Optional[TimeRange]:
    return None if r is None else TimeRange(int(r[0]), int(r[1]))


def pose_lookup(path: Path, src: BagSource, scan: Scan) -> PoseLookup:
    """The lookup for `src`'s pose source; InputError when it has nothing to give."""
    if src.pose_topic:
        if len(scan.track) == 0:
            raise InputError(f"{path}: pose topic {src.pose_topic} has no valid messages")
        desc = f"topic {src.pose_topic} in frame {', '.join(sorted(scan.pose_frames))}"
        return PoseLookup(scan, desc, _range(scan.track.time_range()))
    try:
        scan.tf.chain(src.tf_parent, src.tf_child)
        rng = scan.tf.time_range(src.tf_parent, src.tf_child)
    except TFError as e:
        raise InputError(f"{path}: {e}") from None
    return PoseLookup(scan, f"tf {src.tf_parent} -> {src.tf_child}", _range(rng),
                      src.tf_parent, src.tf_child)
