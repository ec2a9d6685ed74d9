"""Message type names a bag is read with, and the check of the requested topics against the
bag's topics (TopicPlan: what the scan reads, with the camera info topic filled in)."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Optional, Sequence

from ...core.errors import InputError
from .options import BagSource

IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")
CAMERA_INFO_TYPE = "sensor_msgs/msg/CameraInfo"
TF_TYPE = "tf2_msgs/msg/TFMessage"
POSE_TYPES = ("geometry_msgs/msg/PoseStamped", "geometry_msgs/msg/PoseWithCovarianceStamped",
              "geometry_msgs/msg/TransformStamped", "nav_msgs/msg/Odometry")
TF_TOPICS = {"/tf": False, "/tf_static": True}  # topic -> static


@dataclass(frozen=True)
class TopicPlan:
    """The topics one read uses and their message types (None: not read)."""

    image_topic: str
    image_type: str
    camera_info_topic: Optional[str]
    depth_topic: Optional[str]
    pose_topic: Optional[str]
    pose_type: Optional[str]
    tf_topics: tuple[str, ...]


def topic_list(types: dict) -> str:
    return ", ".join(f"{t} ({ty})" for t, ty in sorted(types.items())) or "none"


def camera_info_guess(image_topic: str) -> str:
    """The camera_info beside an image topic (/cam/image_raw[/compressed] -> /cam/camera_info)."""
    t = image_topic.rstrip("/")
    if t.endswith("/compressed") or t.endswith("/compressedDepth"):
        t = t.rsplit("/", 1)[0]
    return (t.rsplit("/", 1)[0] if "/" in t else "") + "/camera_info"


def _require(path: Path, src: BagSource, types: dict, field: str,
             allowed: Sequence[str]) -> str:
    topic = getattr(src, field)
    if topic not in types:
        raise InputError(f"{path}: {src.label(field)} {topic} is not in the bag; topics: "
                         f"{topic_list(types)}")
    ty = types[topic]
    if ty not in allowed:
        raise InputError(f"{path}: {src.label(field)} {topic} is {ty}, expected "
                         f"{' or '.join(allowed)}")
    return ty


def _camera_info_topic(path: Path, src: BagSource, types: dict) -> Optional[str]:
    if src.intrinsics is not None:
        return None
    if src.camera_info_topic:
        _require(path, src, types, "camera_info_topic", (CAMERA_INFO_TYPE,))
        return src.camera_info_topic
    guess = camera_info_guess(src.image_topic)
    if types.get(guess) != CAMERA_INFO_TYPE:
        infos = [t for t, ty in sorted(types.items()) if ty == CAMERA_INFO_TYPE]
        raise InputError(f"{path}: no intrinsics for {src.image_topic}: {guess} is not in the "
                         f"bag; give {src.label('camera_info_topic')} (CameraInfo topics: "
                         f"{', '.join(infos) or 'none'}) or {src.label('intrinsics')}")
    return guess


def plan_topics(path: Path, src: BagSource, types: dict) -> TopicPlan:
    """Check the requested topics and their types against `types` (topic -> message type)."""
    image_type = _require(path, src, types, "image_topic", IMAGE_TYPES)
    if src.depth_topic:
        _require(path, src, types, "depth_topic", IMAGE_TYPES)
    info_topic = _camera_info_topic(path, src, types)
    pose_type, tf_topics = None, ()
    if src.pose_topic:
        pose_type = _require(path, src, types, "pose_topic", POSE_TYPES)
    else:
        tf_topics = tuple(t for t in TF_TOPICS if types.get(t) == TF_TYPE)
        if not tf_topics:
            raise InputError(f"{path}: {src.label('tf_parent')}/{src.label('tf_child')} need "
                             f"/tf or /tf_static, which the bag lacks; topics: "
                             f"{topic_list(types)}")
    return TopicPlan(src.image_topic, image_type, info_topic, src.depth_topic or None,
                     src.pose_topic or None, pose_type, tf_topics)
