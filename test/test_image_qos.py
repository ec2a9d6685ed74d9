"""ros/image_qos.py: the input subscriptions' QoS by image_qos and the publishers' offers,
and which QoS overrides a user gave."""
from __future__ import annotations

from rclpy.qos import HistoryPolicy, QoSPolicyKind, ReliabilityPolicy

from acesel_ros.ros import image_qos
from acesel_ros.ros.node_config import IMAGE_QOS, SPECS


def test_auto_is_reliable_only_when_every_publisher_is():
    assert image_qos.choose("auto", [True]).reliable
    assert image_qos.choose("auto", [True, True]).reliable
    mixed = image_qos.choose("auto", [True, False])
    assert not mixed.reliable and "1 best effort" in mixed.reason
    assert not image_qos.choose("auto", [False]).reliable
    none = image_qos.choose("auto", [])
    assert not none.reliable and "no publisher" in none.reason


def test_fixed_modes_ignore_the_publishers():
    assert image_qos.choose("reliable", [False]).reliable
    assert not image_qos.choose("sensor_data", [True]).reliable
    assert IMAGE_QOS == image_qos.MODES and SPECS["image_qos"].default == "auto"


def test_profiles_keep_last_and_reliability():
    rel = image_qos.profile(image_qos.QosChoice(True, ""), image_qos.IMAGE_DEPTH)
    assert rel.reliability == ReliabilityPolicy.RELIABLE
    assert rel.history == HistoryPolicy.KEEP_LAST and rel.depth == image_qos.IMAGE_DEPTH
    be = image_qos.profile(image_qos.QosChoice(False, ""), 7)
    assert be.reliability == ReliabilityPolicy.BEST_EFFORT and be.depth == 7
    assert image_qos.describe(rel) == f"reliable, keep_last {image_qos.IMAGE_DEPTH}"
    assert image_qos.describe(be) == "best_effort, keep_last 7"


def test_only_the_overridden_policies_are_declared():
    topic = "/robot/image"
    given = {"qos_overrides./robot/image.subscription.reliability": "best_effort",
             "qos_overrides./robot/camera_info.subscription.depth": 3, "map_path": "x"}
    assert image_qos.overridden(topic, given) == (QoSPolicyKind.RELIABILITY,)
    assert image_qos.overridden("/robot/camera_info", given) == (QoSPolicyKind.DEPTH,)
    assert image_qos.overriding_options("/other", given) is None
    opts = image_qos.overriding_options(topic, given)
    assert list(opts.policy_kinds) == [QoSPolicyKind.RELIABILITY]
