"""One decoding for mapping and for queries: the same camera messages, read through the bag path
(a real bag written with the rosbags writer, read by read_bag_frames, messages deserialised by
rosbags) and through the node path (real rclpy messages handed to the localizer node's own
camera_info and image callbacks, its worker passing the result to a recording engine), give
identical pixels and an identical K, and both equal what the encoding says they must be."""
from __future__ import annotations

import time
import uuid
from dataclasses import dataclass, field
from typing import Optional

import cv2
import numpy as np
import pytest

from acesel_ros.core.geometry import make_pose
from acesel_ros.data.bag.options import BagSource
from acesel_ros.data.bag.reader import read_bag_frames
from acesel_ros.io.depth import decode_depth_msg
from bag_fixtures import CIMG, IMG, INFO, PS, T0_NS, BagWriter

H, W = 24, 32
K = np.array([[40.0, 0.0, 15.5], [0.0, 41.0, 11.75], [0.0, 0.0, 1.0]])
RNG = np.random.default_rng(7)
RGB = RNG.integers(0, 256, (H, W, 3), dtype=np.uint8)
GREY = cv2.cvtColor(RGB, cv2.COLOR_RGB2GRAY)
WIDE = RNG.integers(0, 65536, (H, W), dtype=np.uint16)  # 16-bit grey
SMOOTH = cv2.GaussianBlur(RGB, (0, 0), 3.0)  # for JPEG, whose error on noise is large
_ys, _xs = np.mgrid[:H, :W]
# soft-edged colour checkerboard: undistortion visibly moves its edges
CHECKER = cv2.GaussianBlur(np.dstack([((_xs // 4 + _ys // 4) % 2) * 200 + 20,
                                      ((_xs // 6) % 2) * 150 + 50,
                                      ((_ys // 5) % 2) * 180 + 30]).astype(np.uint8), (0, 0), 0.8)


@dataclass(frozen=True)
class RawImage:
    """sensor_msgs/Image fields."""

    encoding: str
    step: int
    data: bytes
    is_bigendian: int = 0
    height: int = H
    width: int = W


@dataclass(frozen=True)
class CompressedPayload:
    """sensor_msgs/CompressedImage fields."""

    format: str
    data: bytes


@dataclass(frozen=True)
class Case:
    name: str
    message: object  # RawImage or CompressedPayload
    expected: np.ndarray
    tolerance: float = 0.0  # mean absolute error allowed against `expected` (lossy formats)


def _rows(arr: np.ndarray, pad: int = 0, dtype: str | None = None) -> tuple[int, bytes]:
    """(step, data) of an array written row by row, each row followed by `pad` bytes."""
    a = np.ascontiguousarray(arr.astype(dtype) if dtype else arr)
    rows = a.reshape(a.shape[0], -1).view(np.uint8)
    out = np.concatenate([rows, np.full((a.shape[0], pad), 0xEE, np.uint8)], 1)
    return out.shape[1], out.tobytes()


def _raw(name, arr, encoding, expected, pad=0, dtype=None, bigendian=0) -> Case:
    step, data = _rows(arr, pad, dtype)
    return Case(name, RawImage(encoding, step, data, bigendian), expected)


def _cases() -> list[Case]:
    alpha = np.full((H, W, 1), 99, np.uint8)
    wide8 = (WIDE // 257).astype(np.uint8)
    ok_jpg, jpg = cv2.imencode(".jpg", SMOOTH[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, 95])
    ok_png, png = cv2.imencode(".png", RGB[:, :, ::-1])
    ok_grey, grey_png = cv2.imencode(".png", GREY)
    assert ok_jpg and ok_png and ok_grey
    return [
        _raw("rgb8", RGB, "rgb8", RGB),
        _raw("bgr8-padded", RGB[:, :, ::-1], "bgr8", RGB, pad=5),
        _raw("rgba8", np.concatenate([RGB, alpha], 2), "rgba8", RGB),
        _raw("bgra8-padded", np.concatenate([RGB[:, :, ::-1], alpha], 2), "bgra8", RGB, pad=2),
        _raw("mono8-padded", GREY, "mono8", GREY, pad=3),
        _raw("8UC1", GREY, "8UC1", GREY),
        _raw("mono16-le-padded", WIDE, "mono16", wide8, pad=2, dtype="<u2"),
        _raw("mono16-be", WIDE, "mono16", wide8, dtype=">u2", bigendian=1),
        _raw("16UC1", WIDE, "16UC1", wide8, dtype="<u2"),
        Case("png-colour", CompressedPayload("png", png.tobytes()), RGB),
        Case("png-grey", CompressedPayload("png", grey_png.tobytes()), GREY),
        Case("jpeg-colour", CompressedPayload("rgb8; jpeg compressed bgr8", jpg.tobytes()), SMOOTH,
             tolerance=3.0),
    ]


CASES = _cases()


@dataclass(frozen=True)
class Calib:
    name: str
    D: tuple = ()
    model: str = "plumb_bob"


CALIBS = [Calib("plumb_bob", (-0.25, 0.08, 0.002, -0.001, 0.01)),
          Calib("rational_polynomial", (-0.2, 0.05, 0.001, 0.001, 0.0, 0.02, 0.0, 0.0),
                "rational_polynomial"),
          Calib("equidistant", (0.05, -0.02, 0.01, 0.0), "equidistant")]


# ---------------------------------------------------------------- the bag path

def _bag_message(m, t: int, msg):
    """(message type, time, rosbags message) of an image payload, for BagWriter.write."""
    header = m.header(t, "camera_optical")
    if isinstance(msg, CompressedPayload):
        return CIMG, t, m.T[CIMG](header=header, format=msg.format,
                                  data=np.frombuffer(msg.data, np.uint8).copy())
    return IMG, t, m.T[IMG](header=header, height=msg.height, width=msg.width,
                            encoding=msg.encoding, is_bigendian=msg.is_bigendian,
                            step=msg.step, data=np.frombuffer(msg.data, np.uint8).copy())


def bag_path(tmp_path, msg, calib: Optional[Calib] = None, depth: Optional[RawImage] = None):
    """(image, K, depth or None) of the one frame read_bag_frames gives for a bag holding
    `msg` on /cam/image_raw (or .../compressed) with camera info and a pose."""
    path = tmp_path / f"b{uuid.uuid4().hex[:6]}"
    compressed = isinstance(msg, CompressedPayload)
    topic = "/cam/image_raw" + ("/compressed" if compressed else "")
    with BagWriter(path, "mcap") as bw:
        m, t = bw.m, T0_NS
        D = None if calib is None else np.array(calib.D)
        model = "plumb_bob" if calib is None else calib.model
        bw.write("/cam/camera_info", INFO, t, m.camera_info(t, K, H, W, D=D, model=model))
        bw.write(topic, *_bag_message(m, t, msg))
        if depth is not None:
            bw.write("/cam/depth", *_bag_message(m, t, depth))
        bw.write("/pose", PS, t, m.pose(t, make_pose(np.eye(3), [1.0, 2.0, 3.0])))
    (frame,), _ = read_bag_frames(BagSource(path, image_topic=topic, pose_topic="/pose",
                                            depth_topic="/cam/depth" if depth else None),
                                  progress=False)
    d = frame.load_depth() if frame.load_depth is not None else None
    return frame.load_image(), frame.K, d


# ---------------------------------------------------------------- the node path

@dataclass
class RecordingEngine:
    """Stands in for the Localizer: records what the node's worker passes to localize()."""

    calls: list = field(default_factory=list)

    def localize(self, image, K):
        from types import SimpleNamespace
        self.calls.append((np.array(image, copy=True), np.array(K, copy=True)))
        return SimpleNamespace(ok=False, pose=None, inliers=0, covariance=None, time_ms=0.1)


@dataclass
class NodeUnderTest:
    node: object
    engine: RecordingEngine

    def run(self, info_msg, image_msg, compressed: bool, timeout: float = 10.0):
        """Feed the node's own callbacks; (image, K) its worker handed to the engine."""
        n = len(self.engine.calls)
        self.node._on_camera_info(info_msg)
        self.node._on_image(image_msg, compressed)
        deadline = time.monotonic() + timeout
        while len(self.engine.calls) == n and time.monotonic() < deadline:
            time.sleep(0.01)
        assert len(self.engine.calls) > n, \
            f"the node did not localize the image (stats: {self.node.stats.totals})"
        return self.engine.calls[-1]


@pytest.fixture(scope="module")
def node_path():
    rclpy = pytest.importorskip("rclpy")
    from rclpy.context import Context
    from rclpy.lifecycle import TransitionCallbackReturn
    from rclpy.parameter import Parameter

    from acesel_ros.ros.localizer_node import LocalizerNode

    ctx = Context()
    rclpy.init(context=ctx)
    engine = RecordingEngine()
    node = LocalizerNode(lambda **_: engine, context=ctx,
                         namespace="/t" + uuid.uuid4().hex[:8],
                         parameter_overrides=[Parameter("map_path", value="unused.acesel"),
                                              Parameter("max_rate_hz", value=0.0)])
    try:
        assert node.trigger_configure() == TransitionCallbackReturn.SUCCESS, node.last_failure
        assert node.trigger_activate() == TransitionCallbackReturn.SUCCESS, node.last_failure
        yield NodeUnderTest(node, engine)
    finally:
        node.destroy_node()
        rclpy.shutdown(context=ctx)


def rclpy_image(msg):
    """The same fields as a real rclpy sensor_msgs message; (message, compressed)."""
    from sensor_msgs.msg import CompressedImage, Image
    if isinstance(msg, CompressedPayload):
        out = CompressedImage(format=msg.format)
        out.data = msg.data
        return out, True
    out = Image(height=msg.height, width=msg.width, encoding=msg.encoding,
                is_bigendian=msg.is_bigendian, step=msg.step)
    out.data = msg.data
    return out, False


def rclpy_camera_info(calib: Optional[Calib] = None):
    from sensor_msgs.msg import CameraInfo
    out = CameraInfo(width=W, height=H, distortion_model="plumb_bob" if calib is None
                     else calib.model)
    out.k = [float(v) for v in K.reshape(-1)]
    out.d = [0.0] * 5 if calib is None else [float(v) for v in calib.D]
    out.p = [float(v) for v in np.hstack([K, np.zeros((3, 1))]).reshape(-1)]
    return out


# ---------------------------------------------------------------- tests

@pytest.mark.parametrize("case", CASES, ids=[c.name for c in CASES])
def test_same_pixels_and_K_from_bag_and_node(case, tmp_path, node_path):
    bag_img, bag_K, _ = bag_path(tmp_path, case.message)
    node_img, node_K = node_path.run(rclpy_camera_info(), *rclpy_image(case.message))
    assert bag_img.dtype == node_img.dtype == np.uint8
    assert bag_img.shape == node_img.shape == case.expected.shape
    np.testing.assert_array_equal(bag_img, node_img)
    np.testing.assert_array_equal(bag_K, K)
    np.testing.assert_array_equal(node_K, K)
    err = np.abs(bag_img.astype(float) - case.expected).mean()
    if case.tolerance:
        assert err <= case.tolerance
    else:
        np.testing.assert_array_equal(bag_img, case.expected)


def _reference_undistort(img: np.ndarray, calib: Calib) -> np.ndarray:
    D = np.array(calib.D)
    if calib.model == "equidistant":
        return cv2.fisheye.undistortImage(img, K, D, Knew=K)
    return cv2.undistort(img, K, D)


@pytest.mark.parametrize("calib", CALIBS, ids=[c.name for c in CALIBS])
def test_same_undistortion_from_bag_and_node(calib, tmp_path, node_path):
    step, data = _rows(CHECKER)
    msg = RawImage("rgb8", step, data)
    bag_img, bag_K, _ = bag_path(tmp_path, msg, calib)
    node_img, node_K = node_path.run(rclpy_camera_info(calib), *rclpy_image(msg))
    np.testing.assert_array_equal(bag_K, K)
    np.testing.assert_array_equal(node_K, K)
    np.testing.assert_array_equal(bag_img, node_img)
    want = _reference_undistort(CHECKER, calib)
    inside = want.max(axis=2) > 0  # both leave what maps from outside the image black
    to_reference = np.abs(bag_img.astype(int) - want)[inside]
    to_input = np.abs(bag_img.astype(int) - CHECKER)[inside]
    assert to_input.mean() > 4 * to_reference.mean()  # the distortion was removed
    assert to_reference.mean() < 1.0 and np.percentile(to_reference, 99) <= 4


@pytest.mark.parametrize("encoding,values,expected", [
    ("16UC1", np.arange(H * W, dtype=np.uint16).reshape(H, W) * 7,
     (np.arange(H * W, dtype=np.uint16).reshape(H, W) * 7).astype(np.float32) * 0.001),
    ("32FC1", np.linspace(0.5, 9.0, H * W, dtype=np.float32).reshape(H, W),
     np.linspace(0.5, 9.0, H * W, dtype=np.float32).reshape(H, W)),
])
def test_same_depth_from_rosbags_and_rclpy_messages(encoding, values, expected, tmp_path):
    """Depth is read by the bag only; the decoder gives the same for an rclpy message."""
    step, data = _rows(values, pad=4)
    depth = RawImage(encoding, step, data)
    step, data = _rows(RGB)
    _img, _K, bag_depth = bag_path(tmp_path, RawImage("rgb8", step, data), depth=depth)
    msg, compressed = rclpy_image(depth)
    np.testing.assert_array_equal(bag_depth, decode_depth_msg(msg, compressed))
    np.testing.assert_array_equal(bag_depth, expected)
