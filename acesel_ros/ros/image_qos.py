"""The QoS of the node's input subscriptions (`image`, `camera_info`), by the parameter
`image_qos`:

- `sensor_data`: best effort (as rclpy's qos_profile_sensor_data, keep last IMAGE_DEPTH);
- `reliable`: reliable, keep last IMAGE_DEPTH (images) / INFO_DEPTH (camera_info);
- `auto` (the default): reliable when every publisher on the topic offers reliable, best
  effort otherwise, or while there is no publisher yet (a best-effort subscription matches
  both kinds of publisher; a reliable one would miss a best-effort driver). `ros2 bag record`
  adapts to the offered QoS in the same way. The node checks again as publishers come and go.

A reliable subscription matters for images larger than Fast DDS's shared-memory segment: such
a sample travels as UDP fragments, and best effort drops the whole sample when one fragment is
lost; reliable delivery resends the fragment. Keep-last history on both sides means a slow
subscriber never blocks the publisher: the newest samples replace unacknowledged old ones.

ROS's QoS overrides (`qos_overrides.<topic>.subscription.reliability|history|depth`, given as
parameters) win over the choice above: only the policies the user overrides are declared as
override parameters, so `auto` keeps choosing the others (docs/ros_node.md, "Transport").
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable, Mapping

from rclpy.qos import (HistoryPolicy, QoSPolicyKind, QoSProfile, ReliabilityPolicy,
                       qos_profile_sensor_data)
from rclpy.qos_overriding_options import QoSOverridingOptions

MODES = ("auto", "sensor_data", "reliable")
# keep last 10 (the default publisher's depth) on both inputs: the executor takes samples in
# bursts on two busy cores, and a reader history of 2 lost a quarter of a reliable 15 Hz
# 640x480 stream (docs/ros_node.md, "Transport")
IMAGE_DEPTH = 10
INFO_DEPTH = 10
OVERRIDABLE = (QoSPolicyKind.RELIABILITY, QoSPolicyKind.HISTORY, QoSPolicyKind.DEPTH)


@dataclass(frozen=True)
class QosChoice:
    """What one input subscription uses and why."""
    reliable: bool
    reason: str  # e.g. "auto: 2 publishers, all reliable"

    @property
    def label(self) -> str:
        return "reliable" if self.reliable else "best_effort"


def choose(mode: str, offered_reliable: Iterable[bool]) -> QosChoice:
    """The reliability for `mode` given the publishers' offered reliability (True = reliable),
    one entry per publisher."""
    if mode == "reliable":
        return QosChoice(True, "image_qos reliable")
    if mode == "sensor_data":
        return QosChoice(False, "image_qos sensor_data")
    offered = list(offered_reliable)
    if not offered:
        return QosChoice(False, "auto: no publisher yet")
    n = len(offered)
    pubs = f"{n} publisher{'s' if n != 1 else ''}"
    if all(offered):
        return QosChoice(True, f"auto: {pubs}, all reliable")
    return QosChoice(False, f"auto: {pubs}, {n - sum(offered)} best effort")


def profile(choice: QosChoice, depth: int) -> QoSProfile:
    """The subscription profile for a choice: keep last `depth`, reliable or best effort (the
    rest as sensor data's)."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=(ReliabilityPolicy.RELIABLE if choice.reliable
                                   else ReliabilityPolicy.BEST_EFFORT),
                      durability=qos_profile_sensor_data.durability)


def override_name(topic: str, policy: QoSPolicyKind) -> str:
    """The parameter name of a subscription QoS override (rclpy's QoSOverridingOptions)."""
    return f"qos_overrides.{topic}.subscription.{policy.name.lower()}"


def overridden(topic: str, given: Mapping[str, object]) -> tuple[QoSPolicyKind, ...]:
    """The policies of `topic`'s subscription that the user overrides among the parameters
    `given` (names -> values, e.g. from --ros-args or a params file)."""
    return tuple(p for p in OVERRIDABLE if override_name(topic, p) in given)


def overriding_options(topic: str, given: Mapping[str, object]):
    """QoSOverridingOptions declaring just the overridden policies, or None when the user
    overrides none."""
    kinds = overridden(topic, given)
    return QoSOverridingOptions(policy_kinds=kinds) if kinds else None


def describe(qos: QoSProfile) -> str:
    """One word set for logs and /diagnostics, e.g. "reliable, keep_last 2"."""
    rel = "reliable" if qos.reliability == ReliabilityPolicy.RELIABLE else "best_effort"
    hist = ("keep_all" if qos.history == HistoryPolicy.KEEP_ALL
            else f"keep_last {qos.depth}")
    return f"{rel}, {hist}"
