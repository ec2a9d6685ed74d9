"""Write small test bags (rosbag2 sqlite3 / mcap, ROS 1) with the `rosbags` writers.

A bag carries images, camera info, the body pose on a PoseStamped topic, the same body pose
on /tf (map -> base_link, moving) and a static base_link -> camera_optical extrinsic on
/tf_static, and optionally aligned depth.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from acesel_ros.core.geometry import make_pose, rotmat_to_quat

T0_NS = 1_700_000_000_123_456_789  # a realistic epoch stamp (precision matters)
OPTICAL_IN_LINK = np.array([[0, 0, 1], [-1, 0, 0], [0, -1, 0]], dtype=np.float64)


def axis_angle(axis, deg) -> np.ndarray:
    return cv2.Rodrigues(np.asarray(axis, float) / np.linalg.norm(axis) * np.radians(deg))[0]


@dataclass
class Scene:
    images: list            # uint8 HxWx3 RGB
    depths: list            # float32 metres
    stamps: list            # int ns (image, depth, camera info, pose stamps)
    body: list              # T_map_base (4x4) at each stamp
    extrinsic: np.ndarray   # T_base_optical
    K: np.ndarray
    cameras: list = field(default_factory=list)  # truth: T_map_optical

    def __post_init__(self):
        self.cameras = [B @ self.extrinsic for B in self.body]


def tiny_scene(n: int = 6, h: int = 48, w: int = 64, seed: int = 0, dt_ns: int = 100_000_000) -> Scene:
    rng = np.random.default_rng(seed)
    images = [rng.integers(0, 256, (h, w, 3), dtype=np.uint8) for _ in range(n)]
    depths = [rng.uniform(0.5, 5.0, (h, w)).astype(np.float32) for _ in range(n)]
    stamps = [T0_NS + i * dt_ns for i in range(n)]
    body = [make_pose(axis_angle([0.1, 0.2, 1.0], 7.0 * i), [0.3 * i, 0.1 * i - 0.2, 0.05 * i])
            for i in range(n)]
    # camera optical frame, 20 cm ahead and 10 cm up of base_link, looking forward, tilted 10 deg down
    E = make_pose(axis_angle([0, 1, 0], 10.0) @ OPTICAL_IN_LINK, [0.2, 0.01, 0.1])
    K = np.array([[52.5, 0, 31.25], [0, 51.0, 23.75], [0, 0, 1.0]])
    return Scene(images, depths, stamps, body, E, K)


class _Msgs:
    """Message builders for one typestore (ROS 2 Jazzy or ROS 1 Noetic spelling)."""

    def __init__(self, ros1: bool):
        from rosbags.typesys import Stores, get_typestore

        self.ros1 = ros1
        self.ts = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_JAZZY)
        if ros1:  # rosbags' Noetic store has no tf2_msgs
            from rosbags.typesys import get_types_from_msg
            self.ts.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms",
                                                "tf2_msgs/msg/TFMessage"))
        self.T = self.ts.types

    def serialize(self, msg, msgtype):
        return self.ts.serialize_ros1(msg, msgtype) if self.ros1 else self.ts.serialize_cdr(msg, msgtype)

    def header(self, t_ns: int, frame: str):
        stamp = self.T["builtin_interfaces/msg/Time"](sec=t_ns // 10**9, nanosec=t_ns % 10**9)
        if self.ros1:
            return self.T["std_msgs/msg/Header"](seq=0, stamp=stamp, frame_id=frame)
        return self.T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame)

    def image(self, t, img, encoding="rgb8", pad=0, frame="camera_optical"):
        h, w = img.shape[:2]
        row = np.ascontiguousarray(img).reshape(h, -1).view(np.uint8)
        data = np.concatenate([row, np.zeros((h, pad), np.uint8)], 1).reshape(-1)
        return self.T["sensor_msgs/msg/Image"](
            header=self.header(t, frame), height=h, width=w, encoding=encoding, is_bigendian=0,
            step=row.shape[1] + pad, data=data)

    def compressed(self, t, data: bytes, fmt="png", frame="camera_optical"):
        return self.T["sensor_msgs/msg/CompressedImage"](
            header=self.header(t, frame), format=fmt, data=np.frombuffer(data, np.uint8).copy())

    def camera_info(self, t, K, h, w, D=None, model="plumb_bob"):
        D = np.zeros(5) if D is None else np.asarray(D, float)
        P = np.hstack([K, np.zeros((3, 1))]).reshape(-1)
        roi = self.T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0,
                                                         do_rectify=False)
        names = ("D", "K", "R", "P") if self.ros1 else ("d", "k", "r", "p")
        vals = dict(zip(names, (D, np.asarray(K, float).reshape(-1), np.eye(3).reshape(-1), P)))
        return self.T["sensor_msgs/msg/CameraInfo"](
            header=self.header(t, "camera_optical"), height=h, width=w, distortion_model=model,
            binning_x=0, binning_y=0, roi=roi, **vals)

    def _pose_parts(self, T):
        q = rotmat_to_quat(T[:3, :3])
        P = self.T["geometry_msgs/msg/Point"](x=T[0, 3], y=T[1, 3], z=T[2, 3])
        V = self.T["geometry_msgs/msg/Vector3"](x=T[0, 3], y=T[1, 3], z=T[2, 3])
        Q = self.T["geometry_msgs/msg/Quaternion"](x=q[1], y=q[2], z=q[3], w=q[0])
        return P, V, Q

    def pose(self, t, T, msgtype="geometry_msgs/msg/PoseStamped", frame="map", child="base_link"):
        P, V, Q = self._pose_parts(T)
        pose = self.T["geometry_msgs/msg/Pose"](position=P, orientation=Q)
        cov = np.zeros(36)
        hdr = self.header(t, frame)
        if msgtype.endswith("/PoseStamped"):
            return self.T[msgtype](header=hdr, pose=pose)
        if msgtype.endswith("PoseWithCovarianceStamped"):
            return self.T[msgtype](header=hdr, pose=self.T["geometry_msgs/msg/PoseWithCovariance"](
                pose=pose, covariance=cov))
        if msgtype.endswith("TransformStamped"):
            return self.transform(t, T, frame, child)
        twist = self.T["geometry_msgs/msg/Twist"](linear=self.T["geometry_msgs/msg/Vector3"](x=0, y=0, z=0),
                                                  angular=self.T["geometry_msgs/msg/Vector3"](x=0, y=0, z=0))
        return self.T["nav_msgs/msg/Odometry"](
            header=hdr, child_frame_id=child,
            pose=self.T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=cov),
            twist=self.T["geometry_msgs/msg/TwistWithCovariance"](twist=twist, covariance=cov))

    def transform(self, t, T, parent, child):
        _P, V, Q = self._pose_parts(T)
        return self.T["geometry_msgs/msg/TransformStamped"](
            header=self.header(t, parent), child_frame_id=child,
            transform=self.T["geometry_msgs/msg/Transform"](translation=V, rotation=Q))

    def tf(self, transforms):
        return self.T["tf2_msgs/msg/TFMessage"](transforms=list(transforms))


class BagWriter:
    """One writer API over rosbag2 (sqlite3 / mcap) and ROS 1."""

    def __init__(self, path: Path, kind: str):
        self.kind = kind
        self.m = _Msgs(ros1=(kind == "ros1"))
        if kind == "ros1":
            from rosbags.rosbag1 import Writer
            self.w = Writer(path)
        else:
            from rosbags.rosbag2 import StoragePlugin, Writer
            plugin = StoragePlugin.MCAP if kind == "mcap" else StoragePlugin.SQLITE3
            self.w = Writer(path, version=9, storage_plugin=plugin)
        self.conns = {}

    def __enter__(self):
        self.w.open()
        return self

    def __exit__(self, *exc):
        self.w.close()
        return False

    def write(self, topic: str, msgtype: str, t_ns: int, msg):
        if topic not in self.conns:
            self.conns[topic] = self.w.add_connection(topic, msgtype, typestore=self.m.ts)
        self.w.write(self.conns[topic], int(t_ns), self.m.serialize(msg, msgtype))


IMG = "sensor_msgs/msg/Image"
CIMG = "sensor_msgs/msg/CompressedImage"
INFO = "sensor_msgs/msg/CameraInfo"
PS = "geometry_msgs/msg/PoseStamped"
TFM = "tf2_msgs/msg/TFMessage"


def write_scene_bag(path: Path, kind: str, scene: Scene, *, encoding: str = "rgb8", pad: int = 0,
                    compressed: bool = False, depth: str | None = None, pose_type: str = PS,
                    pose_offset_ns: int = 0, tf: bool = True, pose_topic: bool = True,
                    D=None, pose_skip=()) -> Path:
    """Write `scene` into a bag of `kind` ("sqlite3", "mcap", "ros1"); returns its path.

    depth: None, "16UC1" (millimetres) or "32FC1" (metres). pose_offset_ns shifts all pose and
    TF stamps (to provoke the no-overlap error); pose_skip: indices written without a pose."""
    with BagWriter(path, kind) as bw:
        m = bw.m
        h, w = scene.images[0].shape[:2]
        bw.write("/tf_static", TFM, scene.stamps[0], m.tf([m.transform(
            scene.stamps[0], scene.extrinsic, "base_link", "camera_optical")]))
        for i, (t, img, d, B) in enumerate(zip(scene.stamps, scene.images, scene.depths, scene.body)):
            tp = t + pose_offset_ns
            if pose_topic and i not in pose_skip:
                bw.write("/robot_pose", pose_type, tp, m.pose(tp, B, pose_type))
            if tf and i not in pose_skip:
                bw.write("/tf", TFM, tp, m.tf([m.transform(tp, B, "map", "base_link")]))
            bw.write("/camera/camera_info", INFO, t, m.camera_info(t, scene.K, h, w, D=D))
            if compressed:
                ok, buf = cv2.imencode(".png", cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
                bw.write("/camera/image_raw/compressed", CIMG, t, m.compressed(t, buf.tobytes()))
            else:
                bw.write("/camera/image_raw", IMG, t, _encode(m, t, img, encoding, pad))
            if depth == "16UC1":
                mm = np.round(d * 1000).astype(np.uint16)
                bw.write("/camera/depth", IMG, t, m.image(t, mm, "16UC1"))
            elif depth == "32FC1":
                bw.write("/camera/depth", IMG, t, m.image(t, d.astype(np.float32), "32FC1"))
    return path


def _encode(m: _Msgs, t: int, img: np.ndarray, encoding: str, pad: int):
    conv = {"rgb8": img, "bgr8": img[:, :, ::-1],
            "rgba8": np.dstack([img, np.full(img.shape[:2], 200, np.uint8)]),
            "bgra8": np.dstack([img[:, :, ::-1], np.full(img.shape[:2], 200, np.uint8)]),
            "mono8": cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)}
    if encoding == "mono16":
        return m.image(t, cv2.cvtColor(img, cv2.COLOR_RGB2GRAY).astype(np.uint16) * 257, "mono16", pad)
    if encoding not in conv:  # an encoding the reader should refuse
        return m.image(t, img, encoding, pad)
    return m.image(t, np.ascontiguousarray(conv[encoding]), encoding, pad)
