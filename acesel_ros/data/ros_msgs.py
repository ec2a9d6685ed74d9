"""ROS message objects (as deserialized by `rosbags` or rclpy) -> numpy (no rclpy import).

Images: sensor_msgs/Image (mono8, mono16, rgb8, bgr8, rgba8, bgra8; any row `step`) and
sensor_msgs/CompressedImage (whatever OpenCV decodes). Depth: 16UC1 millimetres or 32FC1
metres, raw or compressed ("compressedDepth" PNG of 16UC1, or a 16-bit PNG).
Poses: PoseStamped, PoseWithCovarianceStamped, TransformStamped, nav_msgs/Odometry.
Field names are read in both ROS 2 (k, d, p) and ROS 1 (K, D, P) spelling.
"""
from __future__ import annotations

import cv2
import numpy as np

from ..core.errors import InputError

IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")
CAMERA_INFO_TYPE = "sensor_msgs/msg/CameraInfo"
TF_TYPE = "tf2_msgs/msg/TFMessage"
POSE_TYPES = ("geometry_msgs/msg/PoseStamped", "geometry_msgs/msg/PoseWithCovarianceStamped",
              "geometry_msgs/msg/TransformStamped", "nav_msgs/msg/Odometry")

# encoding -> (channels, dtype)
_COLOUR = {"mono8": (1, np.uint8), "8uc1": (1, np.uint8), "mono16": (1, np.uint16),
           "rgb8": (3, np.uint8), "bgr8": (3, np.uint8), "rgba8": (4, np.uint8),
           "bgra8": (4, np.uint8)}
_DEPTH = {"16uc1": (1, np.uint16), "mono16": (1, np.uint16), "32fc1": (1, np.float32)}
COLOUR_ENCODINGS = ("mono8", "mono16", "rgb8", "bgr8", "rgba8", "bgra8")
DEPTH_ENCODINGS = ("16UC1", "32FC1")


def stamp_ns(header) -> int:
    """Header stamp in integer nanoseconds (0 when unset)."""
    st = header.stamp
    return int(st.sec) * 1_000_000_000 + int(st.nanosec)


def _field(msg, *names):
    for n in names:
        if hasattr(msg, n):
            return getattr(msg, n)
    raise AttributeError(names[0])


def _raw_array(msg, table: dict, what: str, where: str) -> tuple[np.ndarray, str]:
    enc = str(msg.encoding)
    spec = table.get(enc.lower())
    if spec is None:
        supported = ", ".join(COLOUR_ENCODINGS if table is _COLOUR else DEPTH_ENCODINGS)
        raise InputError(f"{where}: unsupported {what} encoding '{enc}' (supported: {supported})")
    ch, dt = spec
    h, w = int(msg.height), int(msg.width)
    item = np.dtype(dt).itemsize
    row = w * ch * item
    step = int(msg.step) or row
    data = np.asarray(msg.data, dtype=np.uint8).reshape(-1)
    if h <= 0 or w <= 0 or step < row or data.size < step * (h - 1) + row:
        raise InputError(f"{where}: image buffer of {data.size} bytes does not fit "
                         f"{w}x{h} {enc} with step {step}")
    if data.size < step * h:  # last row unpadded
        data = np.concatenate([data, np.zeros(step * h - data.size, np.uint8)])
    rows = np.ascontiguousarray(data[:step * h].reshape(h, step)[:, :row])
    order = ">" if int(getattr(msg, "is_bigendian", 0)) else "<"
    arr = rows.view(np.dtype(dt).newbyteorder(order) if item > 1 else dt)
    arr = arr.astype(dt, copy=False).reshape(h, w, ch) if ch > 1 else arr.astype(dt).reshape(h, w)
    return np.ascontiguousarray(arr), enc.lower()


def _to_uint8_rgb(img: np.ndarray, order: str) -> np.ndarray:
    """OpenCV-decoded or raw array -> uint8 grey or RGB."""
    if img.dtype == np.uint16:
        img = (img / 257).astype(np.uint8)
    elif img.dtype != np.uint8:
        raise InputError("unsupported image depth")
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[:, :, 0]
    if img.ndim == 3:
        code = {("bgr", 3): cv2.COLOR_BGR2RGB, ("bgr", 4): cv2.COLOR_BGRA2RGB,
                ("rgb", 4): cv2.COLOR_RGBA2RGB}.get((order, img.shape[2]))
        img = cv2.cvtColor(img, code) if code is not None else img
    return np.ascontiguousarray(img)


def decode_image(msg, msgtype: str, where: str) -> np.ndarray:
    """sensor_msgs Image / CompressedImage -> HxW uint8 grey or HxWx3 uint8 RGB."""
    if msgtype.endswith("CompressedImage"):
        fmt = str(msg.format)
        if "compresseddepth" in fmt.lower():
            raise InputError(f"{where}: '{fmt}' is a depth image, not a camera image")
        img = cv2.imdecode(np.asarray(msg.data, dtype=np.uint8).reshape(-1), cv2.IMREAD_UNCHANGED)
        if img is None or img.size == 0:
            raise InputError(f"{where}: cannot decode compressed image (format '{fmt}')")
        return _to_uint8_rgb(img, "bgr")  # OpenCV decodes colour as BGR(A)
    arr, enc = _raw_array(msg, _COLOUR, "image", where)
    return _to_uint8_rgb(arr, "bgr" if enc.startswith("bgr") else "rgb")


def check_image_encoding(msg, msgtype: str, where: str, depth: bool = False) -> None:
    """Raise InputError early for an encoding `decode_image`/`decode_depth` would refuse."""
    if msgtype.endswith("CompressedImage"):
        return
    table = _DEPTH if depth else _COLOUR
    if str(msg.encoding).lower() not in table:
        supported = ", ".join(DEPTH_ENCODINGS if depth else COLOUR_ENCODINGS)
        what = "depth" if depth else "image"
        raise InputError(f"{where}: unsupported {what} encoding '{msg.encoding}' "
                         f"(supported: {supported})")


def decode_depth(msg, msgtype: str, where: str) -> np.ndarray:
    """Depth image -> HxW float32 metres (0 = unknown)."""
    if msgtype.endswith("CompressedImage"):
        fmt = str(msg.format).lower()
        data = np.asarray(msg.data, dtype=np.uint8).reshape(-1)
        if "compresseddepth" in fmt:
            if "32fc1" in fmt:
                raise InputError(f"{where}: compressedDepth 32FC1 is not supported; "
                                 "record 16UC1 or raw depth")
            data = data[12:]  # compressed_depth_image_transport config header
        img = cv2.imdecode(data, cv2.IMREAD_UNCHANGED)
        if img is None or img.dtype != np.uint16 or img.ndim != 2:
            raise InputError(f"{where}: compressed depth must decode to 16-bit single-channel "
                             f"millimetres (format '{msg.format}')")
        return img.astype(np.float32) * 0.001
    arr, enc = _raw_array(msg, _DEPTH, "depth", where)
    if arr.dtype == np.uint16:
        return arr.astype(np.float32) * 0.001
    d = arr.astype(np.float32)
    d[~np.isfinite(d) | (d < 0)] = 0.0
    return d


def camera_info(msg) -> dict:
    """K (3x3), P (3x3 part), D, distortion model and size from a CameraInfo message."""
    K = np.asarray(_field(msg, "k", "K"), dtype=np.float64).reshape(3, 3)
    P = np.asarray(_field(msg, "p", "P"), dtype=np.float64).reshape(3, 4)[:, :3]
    D = np.asarray(_field(msg, "d", "D"), dtype=np.float64).reshape(-1)
    return {"K": K, "P": P, "D": D, "model": str(msg.distortion_model),
            "width": int(msg.width), "height": int(msg.height),
            "frame_id": str(msg.header.frame_id)}


def _xyz(v) -> list[float]:
    return [float(v.x), float(v.y), float(v.z)]


def _wxyz(q) -> list[float]:
    return [float(q.w), float(q.x), float(q.y), float(q.z)]


def pose_of(msg, msgtype: str) -> tuple[list[float], list[float]]:
    """(translation xyz, quaternion wxyz) of a pose-like message."""
    if msgtype.endswith("TransformStamped"):
        return _xyz(msg.transform.translation), _wxyz(msg.transform.rotation)
    if msgtype.endswith("PoseStamped"):
        pose = msg.pose
    else:  # PoseWithCovarianceStamped, Odometry: pose.pose
        pose = msg.pose.pose
    return _xyz(pose.position), _wxyz(pose.orientation)
