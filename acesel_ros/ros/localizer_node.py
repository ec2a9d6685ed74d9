"""ROS 2 node `localizer`: images in, camera poses in the map out (SPEC §5).

    ros2 run acesel_ros localizer --ros-args -p map_path:=scene.acesel \
        -r image:=/camera/color/image_raw -r camera_info:=/camera/color/camera_info

Callbacks only hand images to a one-slot mailbox; a single worker thread decodes, undistorts
and localizes the newest one (at most max_rate_hz per second) and publishes `pose` and
`pose_with_covariance` stamped with the image's stamp. See docs/ros_node.md.
"""
from __future__ import annotations

import os
import re
import sys
import time
from dataclasses import dataclass
from typing import Any, Callable, Optional

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from sensor_msgs.msg import CameraInfo, CompressedImage, Image

from ..core.errors import InputError
from .camera_model import CameraModel, Undistorter, camera_model_from_msg
from .conversions import (camera_to_base_covariance, camera_to_base_pose, extrinsic_matrix,
                          pose_stamped, pose_with_covariance_stamped, usable_pose)
from .image_codec import DecodeError, decode_compressed_msg, decode_image_msg
from .node_config import PARAMS, NodeConfig, check_runtime, parse_config
from .stats import ERROR, OK, WARN, NodeStats
from .worker import InferenceWorker

PROG = "acesel-localizer"
LOG_THROTTLE_S = 5.0
_LEVELS = {OK: DiagnosticStatus.OK, WARN: DiagnosticStatus.WARN, ERROR: DiagnosticStatus.ERROR}

LocalizerFactory = Callable[..., Any]


def default_localizer_factory(*, map_path: str, encoder_path: Optional[str], device: str,
                              min_inliers: int, image_height: Optional[int]):
    """The real engine (imported here so that `--help` and bad parameters answer fast). A map
    that fails the map checks (core/mapcheck.py) raises MapFormatError, one line naming the
    file, the field and its value; the node prints it and exits 2."""
    for name, path in (("map_path", map_path), ("encoder_path", encoder_path)):
        if path is not None and not os.path.isfile(path):
            raise InputError(f"parameter {name}: {path}: no such file")
    from ..core.localizer import Localizer
    return Localizer(map_path, encoder_path=encoder_path, device=device,
                     min_inliers=min_inliers, image_height=image_height)


@dataclass
class _Job:
    msg: Any
    compressed: bool
    camera: CameraModel
    received: float  # time.monotonic() when the callback got it


class LocalizerNode(Node):
    """The localizer node. `localizer_factory(**kwargs)` builds the engine from the
    parameters (map_path, encoder_path, device, min_inliers, image_height); it defaults to
    acesel_ros.core.localizer.Localizer. Raises InputError on bad parameters or map."""

    def __init__(self, localizer_factory: Optional[LocalizerFactory] = None, *,
                 node_name: str = "localizer", **node_kwargs):
        super().__init__(node_name, **node_kwargs)
        self._closing = False
        self._log_last: dict[str, float] = {}
        self._log_suppressed: dict[str, int] = {}
        self.config = self._read_parameters()
        cfg = self.config
        self._T_base_cam = extrinsic_matrix(cfg.camera_to_base) if cfg.base_frame else None
        factory = localizer_factory or default_localizer_factory
        self.localizer = factory(map_path=cfg.map_path, encoder_path=cfg.encoder_path,
                                 device=cfg.device, min_inliers=cfg.min_inliers,
                                 image_height=cfg.image_height)
        self._publish_initialpose = cfg.publish_initialpose
        self._initialpose_sent = False
        self._camera: Optional[CameraModel] = None
        self._camera_error: Optional[str] = None
        self._camera_key = None
        self._undistort = Undistorter()
        self.stats = NodeStats()

        reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        self._pose_pub = self.create_publisher(PoseStamped, "pose", reliable)
        self._pose_cov_pub = self.create_publisher(PoseWithCovarianceStamped,
                                                   "pose_with_covariance", reliable)
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self._initialpose_pub = self.create_publisher(PoseWithCovarianceStamped,
                                                      "/initialpose", latched)
        self._diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", reliable)

        self._worker = InferenceWorker(self._process, cfg.max_rate_hz, self._on_worker_error)
        self._worker.start()
        if cfg.image_transport == "compressed":
            self._image_topic = self.resolve_topic_name("image") + "/compressed"
            self.create_subscription(CompressedImage, self._image_topic,
                                     lambda m: self._on_image(m, True), qos_profile_sensor_data)
        else:
            self._image_topic = self.resolve_topic_name("image")
            self.create_subscription(Image, "image", lambda m: self._on_image(m, False),
                                     qos_profile_sensor_data)
        self._info_topic = self.resolve_topic_name("camera_info")
        self.create_subscription(CameraInfo, "camera_info", self._on_camera_info,
                                 qos_profile_sensor_data)
        self.create_timer(1.0, self._publish_diagnostics)
        self.add_on_set_parameters_callback(self._on_set_parameters)

        if cfg.publish_initialpose and not cfg.base_frame:
            self.get_logger().warning("publish_initialpose is set but base_frame is empty: "
                                      "/initialpose will carry the camera optical frame pose")
        what = f"{cfg.base_frame} (from camera_to_base)" if cfg.base_frame else "camera"
        self.get_logger().info(
            f"ready: map {cfg.map_path}; {self._image_topic} + {self._info_topic} -> "
            f"{self.resolve_topic_name('pose')} ({what} pose in '{cfg.map_frame}'), "
            f"min_inliers {cfg.min_inliers}, max_rate_hz {cfg.max_rate_hz:g}")

    # ----- parameters -----
    def _read_parameters(self) -> NodeConfig:
        for spec in PARAMS:
            desc = ParameterDescriptor(name=spec.name, description=spec.description,
                                       dynamic_typing=True, read_only=not spec.runtime)
            self.declare_parameter(spec.name, spec.default, desc)
        return parse_config({s.name: self.get_parameter(s.name).value for s in PARAMS})

    def _on_set_parameters(self, params) -> SetParametersResult:
        runtime = {s.name for s in PARAMS if s.runtime}
        new = {}
        for p in params:
            if p.name in runtime:
                try:
                    new[p.name] = check_runtime(p.name, p.value)
                except InputError as exc:
                    return SetParametersResult(successful=False, reason=str(exc))
        if "max_rate_hz" in new:
            self._worker.max_rate_hz = new["max_rate_hz"]
        if "publish_initialpose" in new:
            self._publish_initialpose = new["publish_initialpose"]
        return SetParametersResult(successful=True)

    # ----- callbacks (executor thread; never block) -----
    def _on_camera_info(self, msg: CameraInfo) -> None:
        key = (tuple(msg.k), tuple(msg.d), msg.distortion_model, msg.width, msg.height,
               msg.binning_x, msg.binning_y, msg.roi.width, msg.roi.height)
        if key == self._camera_key:
            return
        self._camera_key = key
        try:
            self._camera, self._camera_error = camera_model_from_msg(msg), None
        except DecodeError as exc:
            self._camera, self._camera_error = None, str(exc)
            self._warn(f"ignoring camera_info on {self._info_topic}: {exc}")

    def _on_image(self, msg, compressed: bool) -> None:
        self.stats.received()
        camera = self._camera
        if camera is None:
            if self._camera_error:
                self._reject(f"camera_info on {self._info_topic} is unusable: "
                             f"{self._camera_error}")
            else:
                self._reject(f"no camera_info received yet on {self._info_topic}")
            return
        self._worker.submit(_Job(msg, compressed, camera, time.monotonic()))

    # ----- worker thread -----
    def _process(self, job: _Job) -> None:
        try:
            img = decode_compressed_msg(job.msg) if job.compressed else decode_image_msg(job.msg)
            job.camera.check_image_size(img.shape[1], img.shape[0])
            img = self._undistort(img, job.camera)
        except DecodeError as exc:
            self._reject(str(exc))
            return
        t0 = time.perf_counter()
        try:
            result = self.localizer.localize(img, job.camera.K)
        except Exception as exc:  # noqa: BLE001 - one bad frame must not stop the node
            self._fail(f"localizer failed: {type(exc).__name__}: {exc}")
            return
        inference_ms = getattr(result, "time_ms", None) or (time.perf_counter() - t0) * 1e3
        self.stats.processed(result.inliers, inference_ms)
        if not result.ok or result.inliers < self.config.min_inliers:
            return
        if not usable_pose(result.pose):
            self._fail("localizer returned a pose that is not a finite rigid transform")
            return
        T, cov = result.pose, result.covariance
        if self._T_base_cam is not None:
            if cov is not None:
                cov = camera_to_base_covariance(cov, T, self._T_base_cam)
            T = camera_to_base_pose(T, self._T_base_cam)
        stamp, frame = job.msg.header.stamp, self.config.map_frame
        with_cov = pose_with_covariance_stamped(T, cov, stamp, frame)
        if self._closing:
            return
        self._pose_pub.publish(pose_stamped(T, stamp, frame))
        self._pose_cov_pub.publish(with_cov)
        if self._publish_initialpose and not self._initialpose_sent:
            self._initialpose_pub.publish(with_cov)
            self._initialpose_sent = True
            self.get_logger().info(f"published /initialpose ({result.inliers} inliers)")
        self.stats.published((time.monotonic() - job.received) * 1e3)

    def _on_worker_error(self, exc: Exception) -> None:
        if not self._closing:
            self._fail(f"internal error: {type(exc).__name__}: {exc}")

    # ----- reporting -----
    def _warn(self, text: str) -> None:
        """Log a warning, at most once per LOG_THROTTLE_S for each kind of message."""
        key = re.sub(r"[-+.\d]+", "#", text)
        now = time.monotonic()
        last = self._log_last.get(key)
        if last is not None and now - last < LOG_THROTTLE_S:
            self._log_suppressed[key] = self._log_suppressed.get(key, 0) + 1
            return
        n = self._log_suppressed.pop(key, 0)
        self._log_last[key] = now
        self.get_logger().warning(text + (f" ({n} more since the last report)" if n else ""))

    def _reject(self, reason: str) -> None:
        self.stats.rejected(reason)
        self._warn(f"dropping image on {self._image_topic}: {reason}")

    def _fail(self, reason: str) -> None:
        self.stats.error(reason)
        self._warn(reason)

    def _publish_diagnostics(self) -> None:
        level, message, values = self.stats.window(self._worker.dropped)
        name = f"{self.get_fully_qualified_name().lstrip('/')}: localization"
        status = DiagnosticStatus(level=_LEVELS[level], name=name,
                                  message=message, hardware_id=os.path.basename(
                                      self.config.map_path))
        status.values = [KeyValue(key=k, value=v) for k, v in values]
        arr = DiagnosticArray()
        arr.header.stamp = self.get_clock().now().to_msg()
        arr.status = [status]
        self._diag_pub.publish(arr)

    def close(self) -> None:
        """Stop the worker (waits up to 2 s for a localization in progress)."""
        self._closing = True
        self._worker.stop(timeout=2.0)

    def destroy_node(self):
        self.close()
        return super().destroy_node()


USAGE = f"""usage: {PROG} [--ros-args -p NAME:=VALUE ... -r FROM:=TO ...]
       ros2 run acesel_ros localizer --ros-args -p map_path:=MAP.acesel

Localizes camera images against an acesel map and publishes the poses (see docs/ros_node.md).
Subscribes: image (sensor_msgs/Image), camera_info (sensor_msgs/CameraInfo).
Publishes: pose (PoseStamped), pose_with_covariance (PoseWithCovarianceStamped), /diagnostics.
Parameters (defaults as in config/localizer.yaml):
""" + "\n".join(f"  {s.name} (default {s.default!r}): {s.description}" for s in PARAMS)


def run(argv=None, localizer_factory: Optional[LocalizerFactory] = None) -> int:
    """Run the node until SIGINT/SIGTERM. argv excludes the program name (None: sys.argv[1:]).
    Returns the exit status: 0 clean shutdown, 2 bad parameters or map."""
    args = [PROG] + list(sys.argv[1:] if argv is None else argv)
    try:
        user_args = rclpy.utilities.remove_ros_args(args)[1:]
    except Exception as exc:  # noqa: BLE001 - malformed --ros-args
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2
    if user_args and user_args[0] in ("-h", "--help"):
        print(USAGE)
        return 0
    if user_args:
        print(f"{PROG}: error: unexpected arguments {' '.join(user_args)} "
              "(parameters go after --ros-args as -p NAME:=VALUE)", file=sys.stderr)
        return 2
    try:
        rclpy.init(args=args)
    except Exception as exc:  # noqa: BLE001 - e.g. a bad ROS argument
        print(f"{PROG}: error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
    node = None
    try:
        node = LocalizerNode(localizer_factory)
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        executor.spin()
    except InputError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


def main(argv=None) -> int:
    """Console script `acesel-localizer` / `ros2 run acesel_ros localizer`.

    Run as a program (argv None), the process ends right after the clean shutdown, without
    the interpreter's teardown: by then the node is destroyed and ROS is shut down, and
    tearing torch down alone can take several seconds on a busy machine, which would break
    "SIGINT -> exit within 5 s"."""
    rc = run(argv)
    if argv is None and "torch" in sys.modules:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(rc)
    return rc


if __name__ == "__main__":
    sys.exit(main())
