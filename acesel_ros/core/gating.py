"""Which localized frames to publish: the confidence bar, optionally helped by the recent track.

Fed (stamp, pose, inliers) for every localized frame in order, `SequenceGate.feed` answers
accept (publish), hold (a jump waiting for confirmation; not published) or reject, with a reason.

- Off (the default: `low_inliers` 0 and `confirm_frames` 0): accept iff inliers >= min_inliers.
- `low_inliers` (< min_inliers): a frame with low_inliers <= inliers < min_inliers is accepted
  when it agrees with the track, i.e. lies within the jump bounds of the last accepted pose.
- `confirm_frames` (>= 1): a confident frame that does not agree with the track (a jump) is held;
  it is accepted once `confirm_frames` consecutive confident frames (itself included) agree with
  each other, and becomes the new track. A frame that agrees with the track ends a pending jump.
- Agreement: position within max_jump_m and rotation within max_jump_deg of the reference pose,
  per second elapsed between the two stamps and at least one second's worth (so a slow frame
  rate or a short gap is not a jump; after a gap of dt seconds a frame may be dt x max_jump_m
  away).
- No track yet (start, after `reset()`, or when stamps go backwards, e.g. a bag restarted):
  a confident frame is accepted and starts the track; a low-inlier frame is rejected.

Pure Python + numpy; the node keeps one gate and resets it on each activation.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum
from typing import Optional

import numpy as np


class Decision(Enum):
    ACCEPT = "accept"
    HOLD = "hold"
    REJECT = "reject"


@dataclass(frozen=True)
class Verdict:
    decision: Decision
    reason: str

    @property
    def accepted(self) -> bool:
        return self.decision is Decision.ACCEPT


@dataclass(frozen=True)
class GateConfig:
    min_inliers: int = 100
    low_inliers: int = 0      # 0 = off; must be < min_inliers to have an effect
    max_jump_m: float = 0.5
    max_jump_deg: float = 10.0
    confirm_frames: int = 0   # 0 = a jump is accepted at once

    @property
    def uses_low_inliers(self) -> bool:
        return 0 < self.low_inliers < self.min_inliers

    @property
    def uses_track(self) -> bool:
        return self.uses_low_inliers or self.confirm_frames > 0


COUNTERS = ("accepted", "accepted_on_track", "accepted_jumps", "held", "rejected_low_inliers",
            "rejected_off_track")


@dataclass
class _Pose:
    stamp: float
    T: np.ndarray


def pose_distance(A: np.ndarray, B: np.ndarray) -> tuple[float, float]:
    """(metres, degrees) between two 4x4 poses."""
    dt = float(np.linalg.norm(A[:3, 3] - B[:3, 3]))
    cos = (np.trace(A[:3, :3].T @ B[:3, :3]) - 1.0) / 2.0
    return dt, math.degrees(math.acos(min(1.0, max(-1.0, cos))))


class SequenceGate:
    def __init__(self, config: GateConfig):
        self.config = config
        self.counts = {k: 0 for k in COUNTERS}
        self._track: Optional[_Pose] = None
        self._pending: list[_Pose] = []

    def reset(self) -> None:
        """Forget the track and any pending jump (counts are kept)."""
        self._track, self._pending = None, []

    def _agrees(self, ref: _Pose, stamp: float, T: np.ndarray) -> tuple[bool, float, float]:
        metres, degrees = pose_distance(ref.T, T)
        k = max(1.0, stamp - ref.stamp)
        c = self.config
        return metres <= c.max_jump_m * k and degrees <= c.max_jump_deg * k, metres, degrees

    def _accept(self, stamp: float, T: np.ndarray, counter: str, reason: str) -> Verdict:
        self._track, self._pending = _Pose(stamp, T), []
        self.counts["accepted"] += 1
        if counter != "accepted":
            self.counts[counter] += 1
        return Verdict(Decision.ACCEPT, reason)

    def _reject(self, counter: str, reason: str) -> Verdict:
        self.counts[counter] += 1
        return Verdict(Decision.REJECT, reason)

    def feed(self, stamp: float, T: np.ndarray, inliers: int) -> Verdict:
        c = self.config
        T = np.asarray(T, dtype=np.float64)
        confident = inliers >= c.min_inliers
        if not c.uses_track:
            if confident:
                return self._accept(stamp, T, "accepted", f"{inliers} inliers")
            return self._reject("rejected_low_inliers",
                                f"{inliers} inliers < min_inliers {c.min_inliers}")
        floor = c.low_inliers if c.uses_low_inliers else c.min_inliers
        if inliers < floor:
            return self._reject("rejected_low_inliers", f"{inliers} inliers < {floor}")
        if self._track is not None and stamp < self._track.stamp:
            self.reset()  # time went backwards: the old track says nothing about this frame
        if self._track is None:
            if confident:
                return self._accept(stamp, T, "accepted", f"{inliers} inliers, new track")
            return self._reject("rejected_low_inliers", f"{inliers} inliers < min_inliers "
                                f"{c.min_inliers} and no track to agree with")
        ok, metres, degrees = self._agrees(self._track, stamp, T)
        if ok:
            if confident:
                return self._accept(stamp, T, "accepted", f"{inliers} inliers, on track")
            return self._accept(stamp, T, "accepted_on_track",
                                f"{inliers} inliers, agrees with the track "
                                f"({metres:.2f} m, {degrees:.1f} deg)")
        jump = f"{metres:.2f} m / {degrees:.1f} deg from the track"
        if not confident:
            return self._reject("rejected_off_track",
                                f"{inliers} inliers < min_inliers {c.min_inliers} and {jump}")
        if c.confirm_frames <= 1:
            return self._accept(stamp, T, "accepted_jumps", f"{inliers} inliers, jump {jump}")
        if self._pending and self._agrees(self._pending[-1], stamp, T)[0]:
            self._pending.append(_Pose(stamp, T))
        else:
            self._pending = [_Pose(stamp, T)]
        if len(self._pending) >= c.confirm_frames:
            return self._accept(stamp, T, "accepted_jumps",
                                f"{inliers} inliers, jump {jump} confirmed by "
                                f"{len(self._pending)} frames")
        self.counts["held"] += 1
        return Verdict(Decision.HOLD, f"jump {jump} held ({len(self._pending)}/"
                       f"{c.confirm_frames} frames)")
