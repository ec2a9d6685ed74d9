"""core/gating.py: the sequence gate on hand-made (stamp, pose, inliers) sequences."""
from __future__ import annotations

import math

import numpy as np

from acesel_ros.core.gating import Decision, GateConfig, SequenceGate, pose_distance

A, H, R = Decision.ACCEPT, Decision.HOLD, Decision.REJECT


def pose(x, yaw_deg=0.0):
    a = math.radians(yaw_deg)
    T = np.eye(4)
    T[:2, :2] = [[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]]
    T[0, 3] = x
    return T


def run(gate, frames):
    return [gate.feed(t, pose(x, yaw), n).decision for t, x, yaw, n in frames]


def test_off_by_default_is_the_plain_confidence_bar():
    gate = SequenceGate(GateConfig(min_inliers=100))
    assert not gate.config.uses_track
    got = run(gate, [(0.0, 0, 0, 150), (0.1, 50, 0, 99), (0.2, -50, 90, 100)])
    assert got == [A, R, A]  # jumps are not looked at
    assert gate.counts["accepted"] == 2 and gate.counts["rejected_low_inliers"] == 1


def test_low_inlier_frames_are_accepted_only_on_the_track():
    gate = SequenceGate(GateConfig(min_inliers=100, low_inliers=40, max_jump_m=0.5,
                                   max_jump_deg=10.0))
    frames = [
        (0.0, 0.0, 0, 60),    # no track yet: a low-inlier frame cannot start one
        (0.1, 0.0, 0, 150),   # confident: new track
        (0.3, 0.1, 0, 60),    # 0.1 m from the track: accepted on the track
        (0.5, 3.0, 0, 60),    # 2.9 m away: off the track
        (0.6, 0.2, 0, 30),    # below the gate's own floor
        (0.7, 0.2, 20, 60),   # 20 deg turn in 0.4 s: off the track
        (0.8, 0.55, 0, 60),   # 0.45 m: within 0.5 m
        (3.8, 1.95, 0, 60),   # 1.4 m after 3 s: within 3 x 0.5 m
        (4.8, 3.5, 0, 60),    # 1.55 m after 1 s: off the track
    ]
    assert run(gate, frames) == [R, A, A, R, R, R, A, A, R]
    assert gate.counts == {"accepted": 4, "accepted_on_track": 3, "accepted_jumps": 0,
                           "held": 0, "rejected_low_inliers": 2, "rejected_off_track": 3}
    v = gate.feed(5.0, pose(9.0), 60)
    assert v.decision is R and "from the track" in v.reason and "60 inliers" in v.reason


def test_a_jump_is_held_until_confirmed_by_consecutive_agreeing_frames():
    gate = SequenceGate(GateConfig(min_inliers=100, confirm_frames=3, max_jump_m=0.5))
    frames = [
        (0.0, 0.0, 0, 150),   # new track
        (0.2, 0.1, 0, 150),   # on track
        (0.4, 5.0, 0, 150),   # jump: held 1/3
        (0.6, 5.05, 0, 150),  # agrees with the held one: 2/3
        (0.7, 5.1, 0, 40),    # below the bar: ignored, does not break the chain
        (0.8, 5.1, 0, 150),   # 3/3: accepted, the new track
        (1.0, 5.15, 0, 150),  # on the new track
    ]
    assert run(gate, frames) == [A, A, H, H, R, A, A]
    assert gate.counts["held"] == 2 and gate.counts["accepted_jumps"] == 1
    v = gate.feed(1.2, pose(-5.0), 150)
    assert v.decision is H and v.reason.endswith("held (1/3 frames)")


def test_a_frame_on_the_track_or_a_different_jump_restarts_the_confirmation():
    gate = SequenceGate(GateConfig(min_inliers=100, confirm_frames=2))
    frames = [
        (0.0, 0.0, 0, 150),
        (0.2, 5.0, 0, 150),   # jump A: 1/2
        (0.4, -5.0, 0, 150),  # jump B, disagrees with A: restart, 1/2
        (0.6, 0.1, 0, 150),   # back on the track: pending jump dropped
        (0.8, -5.0, 0, 150),  # jump B again: 1/2, not 2/2
        (1.0, -5.1, 0, 150),  # 2/2
    ]
    assert run(gate, frames) == [A, H, H, A, H, A]


def test_jumps_pass_at_once_without_confirmation_and_time_going_back_resets():
    gate = SequenceGate(GateConfig(min_inliers=100, low_inliers=50))
    assert run(gate, [(10.0, 0, 0, 150), (10.2, 8, 0, 150)]) == [A, A]
    assert gate.counts["accepted_jumps"] == 1
    # a bag restarted: an older stamp drops the track, so a low-inlier frame has none to use
    v = gate.feed(1.0, pose(8.0), 60)
    assert v.decision is R and "no track" in v.reason
    gate.reset()
    assert gate.feed(2.0, pose(0.0), 150).reason.endswith("new track")


def test_pose_distance():
    m, d = pose_distance(pose(0.0, 0.0), pose(3.0, 90.0))
    assert m == 3.0 and abs(d - 90.0) < 1e-9
