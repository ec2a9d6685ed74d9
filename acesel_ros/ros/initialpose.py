"""A site's pose prior from `initialpose` (RViz's "2D Pose Estimate", Nav2), and telling the
node's own `initialpose` messages from everyone else's. Pure Python (no rclpy): the messages
are read by their fields.

The node publishes `initialpose` itself (on `~/relocalize`, with `publish_initialpose`) and,
subscribed to the same topic, receives those messages back. rclpy's MessageInfo carries no
publisher gid (Jazzy: source / received timestamps and sequence numbers only), so an own
message is recognised by its content: the node records every message it sends, and a received
one equal to a recent record in header (stamp, frame_id), pose and covariance is its own. A
message goes through serialisation unchanged (float64 for float64), and another sender would
have to send the same stamp and the same pose to the last bit.
"""
from __future__ import annotations

import threading
from collections import deque
from dataclasses import dataclass
from typing import Optional

import numpy as np

from ..core.pose_output import PoseOutput
from ..io.pose import transform_of

OWN_KEPT = 16  # own messages remembered (an echo arrives within milliseconds)


def message_key(msg) -> tuple:
    """What two equal PoseWithCovarianceStamped messages share: stamp, frame, pose, covariance."""
    h, p = msg.header, msg.pose.pose
    return (int(h.stamp.sec), int(h.stamp.nanosec), str(h.frame_id),
            float(p.position.x), float(p.position.y), float(p.position.z),
            float(p.orientation.x), float(p.orientation.y), float(p.orientation.z),
            float(p.orientation.w), tuple(float(v) for v in msg.pose.covariance))


class OwnMessages:
    """The last OWN_KEPT messages the node published on `initialpose`. Thread-safe: the
    inference thread records, the executor thread asks."""

    def __init__(self, kept: int = OWN_KEPT):
        self._lock = threading.Lock()
        self._keys: deque = deque(maxlen=kept)

    def record(self, msg) -> None:
        """Call before publishing: the echo may arrive before publish() returns."""
        key = message_key(msg)
        with self._lock:
            self._keys.append(key)

    def is_own(self, msg) -> bool:
        key = message_key(msg)
        with self._lock:
            return key in self._keys


@dataclass(frozen=True)
class ReceivedPrior:
    """A received initialpose as a prior: the camera's pose in the acesel (site) frame, or
    the one-line reason it was refused."""
    pose: Optional[np.ndarray]
    refusal: str = ""


def prior_from_initialpose(msg, map_frame: str, output: PoseOutput, topic: str) -> ReceivedPrior:
    """The pose of the published frame (base_frame's, else the camera's) in `map_frame` ->
    the camera's pose in the site's frame (output.acesel_pose: the node's output pipeline run
    backwards). Refused: another frame_id, non-finite values or a zero quaternion."""
    frame = str(msg.header.frame_id)
    if frame != map_frame:
        return ReceivedPrior(None, f"ignoring {topic}: frame_id '{frame}' is not map_frame "
                                   f"'{map_frame}' (no transform is looked up)")
    t = transform_of(msg)
    if not (np.isfinite(t.translation).all() and np.isfinite(t.rotation_wxyz).all()) \
            or np.linalg.norm(t.rotation_wxyz) < 1e-9:
        return ReceivedPrior(None, f"ignoring {topic}: the pose is not finite or its "
                                   "quaternion is zero")
    return ReceivedPrior(output.acesel_pose(t.matrix()))
