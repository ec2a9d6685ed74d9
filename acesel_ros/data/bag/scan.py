"""The one pass over a bag: stamps and message references (no pixels), camera info messages,
the pose track or the TF tree, as typed records sorted by stamp.

An image's stamp is its header stamp (the log time when the header is unset). The first
message of each image and depth topic has its encoding checked, so that an unsupported one
fails the read rather than the first `load_image()`.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Optional

from ...core.errors import InputError
from ...io.depth import check_depth_encoding
from ...io.errors import DecodeError
from ...io.image import encoding_name
from ...io.pose import transform_of
from ...io.stamp import stamp_to_ns
from .source import guard
from .store import MsgRef
from .tf_buffer import PoseTrack, TFBuffer
from .topics import TF_TOPICS, TopicPlan


@dataclass(frozen=True)
class ImageSize:
    width: int
    height: int


@dataclass(frozen=True)
class ImageRecord:
    """One image message: stamp, where it lives, its size (None: compressed, known only once
    decoded) and its header frame."""

    stamp_ns: int
    ref: MsgRef
    size: Optional[ImageSize]
    frame_id: str


@dataclass(frozen=True)
class DepthRecord:
    stamp_ns: int
    ref: MsgRef


@dataclass(frozen=True)
class InfoRecord:
    """One CameraInfo message, kept as deserialised (decoded when a frame needs it)."""

    stamp_ns: int
    msg: Any


@dataclass
class Scan:
    """Everything the pass collects."""

    images: list[ImageRecord] = field(default_factory=list)
    depths: list[DepthRecord] = field(default_factory=list)
    infos: list[InfoRecord] = field(default_factory=list)
    track: PoseTrack = field(default_factory=PoseTrack)
    tf: TFBuffer = field(default_factory=TFBuffer)
    pose_frames: set[str] = field(default_factory=set)
    bad_poses: int = 0


class _Ranks:
    """Rank of a message among those of its connection with the same log time."""

    def __init__(self):
        self._last: dict[int, MsgRef] = {}

    def ref(self, conn, log_ns: int) -> MsgRef:
        prev = self._last.get(conn.id)
        rank = prev.rank + 1 if prev is not None and prev.log_ns == log_ns else 0
        ref = MsgRef(conn.topic, conn.id, log_ns, rank, conn.msgtype)
        self._last[conn.id] = ref
        return ref


def _where(path: Path, topic: str, t: int) -> str:
    return f"{path.name}:{topic}@{t / 1e9:.9f}"


def _check_encoding(msg, ref: MsgRef, where: str, depth: bool) -> None:
    if ref.compressed:
        return
    try:
        if depth:
            check_depth_encoding(msg.encoding)
        else:
            encoding_name(msg.encoding)
    except DecodeError as e:
        raise InputError(f"{where}: {e}") from None


def _roles(plan: TopicPlan) -> dict[str, str]:
    roles = {plan.image_topic: "image"}
    if plan.camera_info_topic:
        roles[plan.camera_info_topic] = "info"
    if plan.depth_topic:
        roles[plan.depth_topic] = "depth"
    if plan.pose_topic:
        roles[plan.pose_topic] = "pose"
    roles.update({t: "tf" for t in plan.tf_topics})
    return roles


def _add_tf(scan: Scan, msg, static: bool) -> None:
    for tr in msg.transforms:
        x = transform_of(tr)
        if not scan.tf.add(tr.header.frame_id, tr.child_frame_id, stamp_to_ns(tr.header.stamp),
                           x.translation, x.rotation_wxyz, static=static):
            scan.bad_poses += 1


def scan_bag(reader, path: Path, plan: TopicPlan, progress: bool) -> Scan:
    """Read every message of the planned topics once (a progress bar on a terminal)."""
    from tqdm import tqdm

    roles = _roles(plan)
    conns = [c for c in reader.connections if c.topic in roles]
    total = sum(getattr(c, "msgcount", 0) or 0 for c in conns) or None
    scan, ranks, checked = Scan(), _Ranks(), set()
    bar = tqdm(total=total, desc=f"reading {path.name}", unit="msg", leave=False,
               disable=None if progress else True)  # None: only on a terminal
    it = reader.messages(conns)
    while True:
        with guard(path):
            item = next(it, None)
        if item is None:
            break
        conn, log_ns, raw = item
        bar.update(1)
        role = roles[conn.topic]
        with guard(path, f"cannot decode a {conn.msgtype} message on {conn.topic}"):
            msg = reader.deserialize(raw, conn.msgtype)
        ref = ranks.ref(conn, log_ns)
        if role == "tf":
            _add_tf(scan, msg, TF_TOPICS[conn.topic])
            continue
        t = stamp_to_ns(msg.header.stamp) or log_ns
        if role in ("image", "depth") and conn.topic not in checked:
            _check_encoding(msg, ref, _where(path, conn.topic, t), depth=(role == "depth"))
            checked.add(conn.topic)
        if role == "image":
            size = None if ref.compressed else ImageSize(int(msg.width), int(msg.height))
            scan.images.append(ImageRecord(t, ref, size, str(msg.header.frame_id)))
        elif role == "depth":
            scan.depths.append(DepthRecord(t, ref))
        elif role == "info":
            scan.infos.append(InfoRecord(t, msg))
        else:  # pose topic
            x = transform_of(msg)
            scan.pose_frames.add(str(msg.header.frame_id))
            if not scan.track.add(t, x.translation, x.rotation_wxyz):
                scan.bad_poses += 1
    bar.close()
    for records in (scan.images, scan.depths, scan.infos):
        records.sort(key=lambda r: r.stamp_ns)
    return scan
