"""ROS 2 node `localizer`: images in, camera poses in the map out (docs/ros_node.md).

    ros2 run acesel_ros localizer --ros-args -p map_path:=scene.acesel \
        -r image:=/camera/color/image_raw -r camera_info:=/camera/color/camera_info

A managed (lifecycle) node: `configure` reads the parameters and loads map and encoder,
`activate` subscribes and publishes, `deactivate` stops, `cleanup` frees the model. With
`autostart` (the default) it walks itself to active at start-up. Callbacks only hand images to
a one-slot mailbox; a single worker thread decodes, undistorts and localizes the newest one (at
most max_rate_hz per second; decoding and undistortion are acesel_ros.io's, the same as for
bag input), passes the pose through the gate and publishes `pose` and
`pose_with_covariance` stamped with the image's stamp; `~/relocalize` sends the next gated pose
on `initialpose`. `map_path` may be a site folder (site/localizer.py): the last published
pose is its prior, and so is a pose received on `initialpose` (RViz, Nav2; ros/initialpose.py:
read in map_frame through the output pipeline backwards, the node's own messages ignored);
`~/relocalize` and each activation clear it, /diagnostics reports the active cell, the cell
loads and where the prior came from. A single map has no prior and does not subscribe
`initialpose`. See docs/ros_node.md.

The process around it (command line, autostart, spinning) is ros/process.py; /diagnostics is
built by ros/diagnostics.py, log throttling is ros/log_throttle.py.
"""
from __future__ import annotations

import functools
import os
import sys
import threading
import time
from dataclasses import dataclass, replace
from typing import Any, Callable, Optional

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.lifecycle import LifecycleNode, TransitionCallbackReturn
from rclpy.qos import DurabilityPolicy, QoSPolicyKind, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import CameraInfo, CompressedImage, Image
from std_srvs.srv import Trigger

from ..core.errors import InputError
from ..core.gating import SequenceGate
from ..core.memory import release_memory
from ..core.pose_output import PoseOutput
from ..io.camera_image import camera_image
from ..io.camera_info import CameraModel, camera_model_from_msg, is_rectified_topic
from ..io.errors import DecodeError
from ..io.pose import extrinsic_matrix, usable_pose
from ..io.stamp import stamp_to_ns, stamp_to_sec
from . import debug_image, image_qos, process
from .conversions import pose_stamped, pose_with_covariance_stamped
from .diagnostics import diagnostic_array
from .initialpose import OwnMessages, prior_from_initialpose
from .lifecycle import current_state, refuse_unavailable_transitions
from .log_throttle import LogThrottle
from .node_config import (PARAMS, SPECS, NodeConfig, SiteOptions, check_initialpose,
                          check_runtime, check_value, covariance_policy, parse_config)
from .relocalize import Answer, RelocalizeRequests
from .stats import WARN, NodeStats
from .transport_loss import TransportLoss
from .worker import InferenceWorker

SUCCESS, FAILURE = TransitionCallbackReturn.SUCCESS, TransitionCallbackReturn.FAILURE
RELIABLE = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
# what AMCL subscribes `initialpose` with (rclcpp::SystemDefaultsQoS: reliable, volatile)
INITIALPOSE_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.VOLATILE)
DEBUG_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE)
HOLD_FOR_INFO_S = 2.0  # the longest an image waits for the stream's first camera_info
INPUT_CHECK_S = 1.0  # how often the inputs' publishers and losses are looked at

LocalizerFactory = Callable[..., Any]


def default_localizer_factory(*, map_path: str, encoder_path: Optional[str], device: str,
                              min_inliers: int, image_height: Optional[int],
                              site: SiteOptions = SiteOptions()):
    """The real engine (imported here so that `--help` and bad parameters answer fast): a
    site folder (site/localizer.py) or a map file. A map that fails the map checks
    (core/mapcheck.py) raises MapFormatError, one line naming the file, the field and its
    value (a site: SiteFormatError naming site.json, the cell and the field); `configure`
    fails with it."""
    from ..site.manifest import is_site

    folder = is_site(map_path)
    for name, path in (("map_path", map_path), ("encoder_path", encoder_path)):
        if path is not None and not os.path.isfile(path) and not (name == "map_path" and folder):
            raise InputError(f"parameter {name}: {path}: no such file"
                             + (" or site folder" if name == "map_path" else ""))
    if folder:
        from ..site.localizer import SiteLocalizer
        return SiteLocalizer(map_path, encoder_path=encoder_path, device=device,
                             min_inliers=min_inliers, image_height=image_height,
                             max_loaded_cells=site.max_loaded_cells,
                             cells_per_query=site.cells_per_query,
                             prior_margin_m=site.prior_margin_m,
                             stop_inliers=site.stop_inliers,
                             cells_per_frame=site.cells_per_frame,
                             cell_heads=site.cell_heads,
                             background=True,  # a query never waits for a cell to load
                             warm_start=True)  # the first cells load from configure on
    from ..core.localizer import Localizer
    return Localizer(map_path, encoder_path=encoder_path, device=device,
                     min_inliers=min_inliers, image_height=image_height)


def _one_line(exc: BaseException) -> str:
    if isinstance(exc, InputError):
        return str(exc)
    return f"{type(exc).__name__}: {' '.join(str(exc).split())}"


def _transition(step: str):
    """A transition callback that raises reports the failure (LocalizerNode._report_failure)
    and returns ERROR (rclpy would turn the exception into ERROR without saying why); the
    state machine then runs on_error: SUCCESS leads to unconfigured, anything else to
    finalized."""
    def decorate(fn):
        @functools.wraps(fn)
        def wrapper(self, state):
            try:
                return fn(self, state)
            except Exception as exc:  # noqa: BLE001 - reported, and the state machine recovers
                self._report_failure(step, exc)
                return TransitionCallbackReturn.ERROR
        return wrapper
    return decorate


@dataclass
class _Job:
    msg: Any
    compressed: bool
    camera: Optional[CameraModel]  # None only while held for the first camera_info
    received: float  # time.monotonic() when the callback got it
    generation: int  # the activation it belongs to


class LocalizerNode(LifecycleNode):
    """The localizer node. `localizer_factory(**kwargs)` builds the engine from the
    parameters (map_path, encoder_path, device, min_inliers, image_height, site: the site
    limits, a SiteOptions) in `configure`; it defaults to acesel_ros.core.localizer.Localizer,
    or site.localizer.SiteLocalizer for a site folder. Configure failures (bad parameters or
    map: InputError / MapFormatError, or any error loading the engine) fail the transition
    with a one-line reason in `last_failure` (logged unless `quiet_failures`); so does a
    transition that raises, which then goes through `on_error`."""

    def __init__(self, localizer_factory: Optional[LocalizerFactory] = None, *,
                 node_name: str = "localizer", **node_kwargs):
        super().__init__(node_name, **node_kwargs)
        self._factory = localizer_factory or default_localizer_factory
        self._throttle = LogThrottle()
        self.last_failure = ""
        self.failed_step = ""  # the transition that last_failure is about
        self.quiet_failures = False
        self.stats = NodeStats()
        self._requests = RelocalizeRequests()
        self._own_initialposes = OwnMessages()
        self._prior_lock = threading.Lock()
        self._initialpose_counts = {"taken": 0, "own_ignored": 0, "refused": 0}
        self._generation = 0
        self._active = False
        self._release()
        for spec in PARAMS:
            desc = ParameterDescriptor(name=spec.name, description=spec.description,
                                       dynamic_typing=True)
            self.declare_parameter(spec.name, spec.default, desc)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self._diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", RELIABLE)
        self.create_timer(1.0, self._publish_diagnostics)
        # a coroutine that waits up to relocalize_timeout_s: its own (reentrant) group, so
        # that the other callbacks keep running meanwhile
        self.create_service(Trigger, "~/relocalize", self._on_relocalize,
                            callback_group=ReentrantCallbackGroup())
        refuse_unavailable_transitions(self, self.get_logger().warning)

    def _release(self) -> None:
        """Forget everything `configure` made (the model goes with the last reference; a
        site's cell loader is ended first)."""
        close = getattr(getattr(self, "localizer", None), "close", None)
        if close is not None:
            close()
        self.config: Optional[NodeConfig] = None
        self.localizer = None
        self._output: Optional[PoseOutput] = None
        self._gate: Optional[SequenceGate] = None
        self._pose_pub = self._pose_cov_pub = self._initialpose_pub = None
        self._debug_pub = None
        self._worker: Optional[InferenceWorker] = None
        self._subscriptions_made: list = []
        self._inputs: dict = {}  # "image" / "camera_info" -> (subscription, QosChoice)
        self._input_timer = None
        self._loss: Optional[TransportLoss] = None
        self._camera: Optional[CameraModel] = None
        self._held: Optional[_Job] = None  # an image that came before any camera_info
        self._camera_error: Optional[str] = None
        self._camera_key = None
        self._initialpose_sent = False
        self._last_verdict = ""
        self._prior_source = "none"  # a site's prior: "none", "published" or "initialpose"
        self._initialpose_topic = "initialpose"
        self._loss_report = None

    @property
    def state(self) -> str:
        return current_state(self)[1]

    @property
    def finalized(self) -> bool:
        return self.state == "finalized"

    def _report_failure(self, step: str, exc: BaseException) -> None:
        """Keep a transition's failure for /diagnostics and log it in one line."""
        self.last_failure, self.failed_step = _one_line(exc), step
        if not self.quiet_failures:
            self.get_logger().error(f"{step} failed: {self.last_failure}")

    # ----- lifecycle -----
    @_transition("configure")
    def on_configure(self, state) -> TransitionCallbackReturn:
        try:
            cfg = parse_config({s.name: self.get_parameter(s.name).value for s in PARAMS})
            T_base_cam = (extrinsic_matrix(cfg.camera_to_base, "parameter camera_to_base")
                          if cfg.base_frame else None)
            # the solver's own bar is the gate's lowest one; the gate applies min_inliers
            solver_min = self._solver_min(cfg)
            localizer = self._factory(map_path=cfg.map_path, encoder_path=cfg.encoder_path,
                                      device=cfg.device, min_inliers=solver_min,
                                      image_height=cfg.image_height, site=cfg.site)
        except Exception as exc:  # noqa: BLE001 - any failure: one line, node stays up
            self._report_failure("configure", exc)
            return FAILURE
        self.config, self.localizer, self.last_failure = cfg, localizer, ""
        self._output = PoseOutput(cfg.alignment, T_base_cam, cfg.covariance)
        self._gate = SequenceGate(cfg.gate)
        self._pose_pub = self.create_lifecycle_publisher(PoseStamped, "pose", RELIABLE)
        self._pose_cov_pub = self.create_lifecycle_publisher(PoseWithCovarianceStamped,
                                                             "pose_with_covariance", RELIABLE)
        self._initialpose_pub = self.create_lifecycle_publisher(
            PoseWithCovarianceStamped, "initialpose", INITIALPOSE_QOS)
        self._debug_pub = self.create_lifecycle_publisher(Image, "~/debug_image", DEBUG_QOS)
        self.get_logger().info(f"configured: map {cfg.map_path}")
        return SUCCESS

    @_transition("activate")
    def on_activate(self, state) -> TransitionCallbackReturn:
        cfg = self.config
        self._generation += 1
        self._gate.reset()
        self._clear_prior()  # the camera may have moved while inactive
        self._initialpose_sent = False
        self._camera = self._camera_key = self._camera_error = None
        self._held = None
        self._worker = InferenceWorker(self._process, cfg.max_rate_hz, self._on_worker_error)
        self._worker.start()
        # each kept as soon as made, so that on_error destroys what a failure left behind
        made = self._subscriptions_made
        self._image_topic = self.resolve_topic_name("image") + (
            "/compressed" if cfg.image_transport == "compressed" else "")
        self._info_topic = self.resolve_topic_name("camera_info")
        self._loss = TransportLoss()
        # camera_info first: the executor serves ready subscriptions in the order they were
        # made, so a frame's camera_info is read before its image when both are ready
        for name in ("camera_info", "image"):
            self._subscribe_input(name, self._input_choice(name))
        self._input_timer = self.create_timer(INPUT_CHECK_S, self._check_inputs)
        prior = ""
        if self._is_site():  # a pose prior from RViz / Nav2 (a single map has no prior)
            self._initialpose_topic = self.resolve_topic_name("initialpose")
            made.append(self.create_subscription(PoseWithCovarianceStamped, "initialpose",
                                                 self._on_initialpose, INITIALPOSE_QOS))
            prior = f"; {self._initialpose_topic} sets the site's prior"
        self._active = True
        super().on_activate(state)  # enables the lifecycle publishers
        what = f"{cfg.base_frame} (from camera_to_base)" if cfg.base_frame else "camera"
        self.get_logger().info(
            f"ready: map {cfg.map_path}; {self._image_topic} + {self._info_topic} -> "
            f"{self.resolve_topic_name('pose')} ({what} pose in '{cfg.map_frame}'), "
            f"min_inliers {cfg.min_inliers}, max_rate_hz {cfg.max_rate_hz:g}{prior}; "
            f"QoS image {self._qos_text('image')}, camera_info {self._qos_text('camera_info')}")
        return SUCCESS

    # ----- input subscriptions and their QoS (ros/image_qos.py) -----
    def _input_topic(self, name: str) -> str:
        return self._image_topic if name == "image" else self._info_topic

    def _given_parameters(self) -> dict:
        """The parameter values given at start (--ros-args, params files)."""
        return getattr(self, "_parameter_overrides", {})

    def _input_choice(self, name: str) -> image_qos.QosChoice:
        """Reliable or best effort for input `name`, by image_qos and the topic's publishers
        (a reliability override: what it says)."""
        if QoSPolicyKind.RELIABILITY in image_qos.overridden(self._input_topic(name),
                                                             self._given_parameters()):
            return image_qos.QosChoice(False, "qos_overrides")  # the override decides
        offered = [info.qos_profile.reliability == ReliabilityPolicy.RELIABLE
                   for info in self.get_publishers_info_by_topic(self._input_topic(name))]
        return image_qos.choose(self.config.image_qos, offered)

    def _subscribe_input(self, name: str, choice: image_qos.QosChoice) -> None:
        """(Re-)create the subscription of input `name` with `choice`, the user's QoS
        overrides applied on top."""
        old = self._inputs.pop(name, None)
        if old is not None:
            self.destroy_subscription(old[0])
            self._subscriptions_made.remove(old[0])
        topic = self._input_topic(name)
        depth = image_qos.IMAGE_DEPTH if name == "image" else image_qos.INFO_DEPTH
        overriding = image_qos.overriding_options(topic, self._given_parameters())
        if name == "camera_info":
            msg_type, callback = CameraInfo, self._on_camera_info
        elif self.config.image_transport == "compressed":
            msg_type, callback = CompressedImage, lambda m: self._on_image(m, True)
        else:
            msg_type, callback = Image, lambda m: self._on_image(m, False)
        sub = self.create_subscription(msg_type, topic, callback,
                                       image_qos.profile(choice, depth),
                                       qos_overriding_options=overriding)
        self._subscriptions_made.append(sub)
        self._inputs[name] = (sub, choice)

    def _qos_text(self, name: str) -> str:
        got = self._inputs.get(name)
        if got is None:
            return "none"
        sub, choice = got
        return f"{image_qos.describe(sub.qos_profile)} ({choice.reason})"

    def _check_inputs(self) -> None:
        """Every INPUT_CHECK_S while active: follow the publishers' QoS (image_qos auto) and
        warn when images arrive at well under camera_info's rate."""
        if not self._active or self.config is None:
            return
        for name in ("camera_info", "image"):  # the order they are served in
            got = self._inputs.get(name)
            if got is None or self.config.image_qos != "auto":
                continue
            choice = self._input_choice(name)
            if choice.reliable != got[1].reliable:
                self._subscribe_input(name, choice)
                self.get_logger().info(f"{self._input_topic(name)}: now subscribed "
                                       f"{self._qos_text(name)}")
            elif choice != got[1]:  # the same QoS, for other publishers: say why now
                self._inputs[name] = (got[0], choice)
        loss = self._loss.check() if self._loss is not None else None
        self._loss_report = loss
        if loss is not None and loss.lossy:
            self._warn(
                f"images on {self._image_topic} arrive at {loss.image_rate_hz:.1f} Hz against "
                f"{loss.info_rate_hz:.1f} Hz of camera_info on {self._info_topic}: about "
                f"{100 * loss.lost_fraction:.0f} % of the frames are lost in transport "
                f"({loss.lost_total} so far). Remedies: a reliable publisher with image_qos "
                f"auto or reliable (now {self._qos_text('image')}), image_transport:="
                "compressed, or a Fast DDS profile for large data (config/fastdds_shm.xml, "
                "FASTDDS_BUILTIN_TRANSPORTS=LARGE_DATA; docs/ros_node.md, \"Transport\")")

    def _stop_activity(self) -> None:
        self._active = False
        for sub in self._subscriptions_made:
            self.destroy_subscription(sub)
        self._subscriptions_made = []
        self._inputs = {}
        if self._input_timer is not None:
            self.destroy_timer(self._input_timer)
            self._input_timer = None
        if self._worker is not None:
            self._worker.stop(timeout=2.0)
            self._worker = None
        self._held = None
        self._requests.cancel_all("the node was deactivated before a pose passed the gate")

    @_transition("deactivate")
    def on_deactivate(self, state) -> TransitionCallbackReturn:
        self._stop_activity()
        super().on_deactivate(state)
        self.get_logger().info("deactivated: not subscribed, not publishing")
        return SUCCESS

    def _free(self) -> None:
        for pub in (self._pose_pub, self._pose_cov_pub, self._initialpose_pub, self._debug_pub):
            if pub is not None:
                self.destroy_lifecycle_publisher(pub)
        self._release()
        release_memory()

    @_transition("cleanup")
    def on_cleanup(self, state) -> TransitionCallbackReturn:
        self._free()
        self.get_logger().info("cleaned up: map and model released")
        return SUCCESS

    @_transition("shutdown")
    def on_shutdown(self, state) -> TransitionCallbackReturn:
        if state.label == "active":
            self._stop_activity()
        self._free()
        return SUCCESS

    @_transition("error processing")
    def on_error(self, state) -> TransitionCallbackReturn:
        self._stop_activity()
        self._free()
        return SUCCESS  # back to unconfigured (if this raises: finalized)

    # ----- parameters -----
    def _on_set_parameters(self, params) -> SetParametersResult:
        state = self.state
        runtime = {}
        for p in params:
            spec = SPECS.get(p.name)
            if spec is None:
                continue
            try:
                if spec.runtime:
                    runtime[p.name] = check_runtime(p.name, p.value)
                elif state != "unconfigured":
                    raise InputError(f"parameter {p.name} can only be changed while the node "
                                     f"is unconfigured (it is {state}; deactivate and clean "
                                     "up first)")
                else:
                    check_value(p.name, p.value)
            except InputError as exc:
                return SetParametersResult(successful=False, reason=str(exc))
        cfg = self.config
        if cfg is None or not runtime:
            return SetParametersResult(successful=True)  # configure reads them
        try:
            check_initialpose(runtime.get("publish_initialpose", False), cfg.base_frame)
        except InputError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        cov = {k: (runtime[k] if k in runtime else self.get_parameter(k).value)
               for k in ("covariance_scale", "min_position_std_m", "min_rotation_std_deg")}
        changes = {k: v for k, v in runtime.items() if k in NodeConfig.__dataclass_fields__}
        self.config = replace(cfg, covariance=covariance_policy(cov), **changes)
        self._output = replace(self._output, covariance=self.config.covariance)
        if "max_rate_hz" in runtime and self._worker is not None:
            self._worker.max_rate_hz = runtime["max_rate_hz"]
        return SetParametersResult(successful=True)

    # ----- ~/relocalize -----
    async def _on_relocalize(self, request, response):
        cfg = self.config
        if not self._active or cfg is None:
            refusal = (f"not relocalizing: the node is {self.state}, not active "
                       "(configure and activate it first)")
        elif not cfg.base_frame:
            refusal = ("not relocalizing: initialpose carries the robot base's pose; set "
                       "base_frame and camera_to_base and configure again")
        else:
            refusal = None
        req = self._requests.open() if refusal is None else None
        if req is not None and not self._active:  # deactivated meanwhile
            self._requests.wait(req, 0.0)
            req, refusal = None, "not relocalizing: the node was deactivated"
        if req is None:
            response.success, response.message = False, refusal
            self.get_logger().warning(refusal)
            return response
        self._clear_prior()  # a site: the next query searches every cell
        timeout = cfg.relocalize_timeout_s
        before = self.stats.totals["processed"]
        answer = await self._requests.wait_async(req, timeout)
        if answer is None:
            n = self.stats.totals["processed"] - before
            last = f"; last: {self._last_verdict}" if n and self._last_verdict else ""
            answer = Answer(False, f"no pose passed the gate within {timeout:g} s "
                            f"({n} image(s) localized meanwhile{last})")
        response.success, response.message = answer.success, answer.message
        log = self.get_logger().info if answer.success else self.get_logger().warning
        log(f"relocalize: {answer.message}")
        return response

    # ----- a site's pose prior -----
    def _is_site(self) -> bool:
        return hasattr(self.localizer, "set_prior")

    def _set_prior(self, pose, source: str) -> None:
        """A site localizer's prior (a 4x4 camera pose in the site frame) and where it came
        from ("published", "initialpose"); a map file has none."""
        localizer = self.localizer
        if hasattr(localizer, "set_prior"):
            with self._prior_lock:
                localizer.set_prior(pose)
                self._prior_source = source

    def _clear_prior(self) -> None:
        """A site localizer forgets its pose prior (a map file has none)."""
        localizer = self.localizer
        if hasattr(localizer, "clear_prior"):
            with self._prior_lock:
                localizer.clear_prior()
                self._prior_source = "none"

    def _on_initialpose(self, msg: PoseWithCovarianceStamped) -> None:
        """A pose on `initialpose` (RViz's 2D Pose Estimate, Nav2) becomes a site's prior:
        the node's own messages are ignored, other frames than map_frame refused."""
        cfg, output, localizer = self.config, self._output, self.localizer
        if not self._active or cfg is None or output is None or localizer is None:
            return
        counts = self._initialpose_counts
        if self._own_initialposes.is_own(msg):
            counts["own_ignored"] += 1
            return
        got = prior_from_initialpose(msg, cfg.map_frame, output, self._initialpose_topic)
        if got.pose is None:
            counts["refused"] += 1
            self._warn(got.refusal)
            return
        self._set_prior(got.pose, "initialpose")
        counts["taken"] += 1
        p = got.pose[:3, 3]
        near = getattr(localizer, "cells_near", None)
        cells = near(p) if near is not None else []
        where = (f"cells {', '.join(cells)} first" if cells else
                 "in no cell's bounds, retrieval chooses")
        self.get_logger().info(f"prior from {self._initialpose_topic}: camera at ({p[0]:.2f}, "
                               f"{p[1]:.2f}, {p[2]:.2f}) in the site's frame; {where}")

    # ----- callbacks (executor thread; never block) -----
    def _on_camera_info(self, msg: CameraInfo) -> None:
        loss = self._loss
        if loss is not None:
            loss.on_info(stamp_to_ns(msg.header.stamp))
        key = (tuple(msg.k), tuple(msg.d), tuple(msg.p), msg.distortion_model, msg.width,
               msg.height, msg.binning_x, msg.binning_y, msg.roi.width, msg.roi.height)
        if key == self._camera_key:
            return
        self._camera_key = key
        rectified = is_rectified_topic(self._image_topic)
        try:
            self._camera = camera_model_from_msg(msg, rectified=rectified)
            self._camera_error = None
        except DecodeError as exc:
            self._camera, self._camera_error = None, str(exc)
            self._warn(f"ignoring camera_info on {self._info_topic}: {exc}")
        self._release_held()

    def _release_held(self) -> None:
        """The image that came before any camera_info: localized now that one is here,
        if it came at most HOLD_FOR_INFO_S ago."""
        held, self._held = self._held, None
        worker, camera = self._worker, self._camera
        if held is None or worker is None or camera is None or not self._active:
            return
        if time.monotonic() - held.received > HOLD_FOR_INFO_S:
            self._reject(f"no camera_info received on {self._info_topic} within "
                         f"{HOLD_FOR_INFO_S:g} s of the image")
            return
        worker.submit(replace(held, camera=camera))

    def _on_image(self, msg, compressed: bool) -> None:
        worker = self._worker
        if not self._active or worker is None:
            return
        self.stats.received()
        loss = self._loss
        if loss is not None:
            loss.on_image(stamp_to_ns(msg.header.stamp))
        camera = self._camera
        if camera is None:
            if self._camera_error:
                self._reject(f"camera_info on {self._info_topic} is unusable: "
                             f"{self._camera_error}")
                return
            # a subscription's first camera_info can come after the first image: hold the
            # newest one until it does
            if self._held is not None:
                self._reject(f"no camera_info received yet on {self._info_topic} "
                             f"(a newer image is held for it)")
            self._held = _Job(msg, compressed, None, time.monotonic(), self._generation)
            return
        worker.submit(_Job(msg, compressed, camera, time.monotonic(), self._generation))

    # ----- worker thread -----
    def _current(self, job: _Job) -> bool:
        return self._active and job.generation == self._generation

    def _process(self, job: _Job) -> None:
        # one consistent set for this frame (cleanup may drop them meanwhile; runtime
        # parameter changes apply from the next frame)
        cfg, localizer, output, gate = self.config, self.localizer, self._output, self._gate
        if not self._current(job) or localizer is None or cfg is None:
            return
        try:
            img = camera_image(job.msg, job.compressed, job.camera)
        except DecodeError as exc:
            self._reject(str(exc))
            return
        t0 = time.perf_counter()
        try:
            result = localizer.localize(img, job.camera.K)
        except Exception as exc:  # noqa: BLE001 - one bad frame must not stop the node
            self._fail(f"localizer failed: {type(exc).__name__}: {exc}")
            return
        inference_ms = getattr(result, "time_ms", None) or (time.perf_counter() - t0) * 1e3
        self.stats.processed(result.inliers, inference_ms)
        if not result.ok or result.pose is None:
            self._last_verdict = f"{result.inliers} inliers"
            self._debug(job, img, result, False, f"below the solver's bar "
                        f"({self._solver_min(cfg)} inliers): not published")
            return
        if not usable_pose(result.pose):
            self._fail("localizer returned a pose that is not a finite rigid transform")
            return
        T, cov = output.apply(result.pose, result.covariance)
        stamp, frame = job.msg.header.stamp, cfg.map_frame
        verdict = gate.feed(stamp_to_sec(stamp), T, result.inliers)
        self._last_verdict = verdict.reason
        self._debug(job, img, result, verdict.accepted,
                    f"{'published' if verdict.accepted else 'not published'}: {verdict.reason}")
        if not verdict.accepted or not self._current(job):
            return
        self._set_prior(result.pose, "published")  # a site: where to look first next time
        with_cov = pose_with_covariance_stamped(T, cov, stamp, frame)
        self._pose_pub.publish(pose_stamped(T, stamp, frame))
        self._pose_cov_pub.publish(with_cov)
        first = cfg.publish_initialpose and not self._initialpose_sent
        if first or self._requests.wanted(job.received):
            self._own_initialposes.record(with_cov)  # not to be taken back as a prior
            self._initialpose_pub.publish(with_cov)
            self._initialpose_sent = True
            p = T[:3, 3]
            msg = (f"published initialpose: {result.inliers} inliers, {cfg.base_frame} "
                   f"at ({p[0]:.2f}, {p[1]:.2f}, {p[2]:.2f}) in '{frame}', image stamp "
                   f"{stamp_to_sec(stamp):.3f}")
            if not self._requests.answer(job.received, Answer(True, msg, result.inliers)):
                self.get_logger().info(msg)
        self.stats.published((time.monotonic() - job.received) * 1e3)

    @staticmethod
    def _solver_min(cfg: NodeConfig) -> int:
        return cfg.gate.low_inliers if cfg.gate.uses_low_inliers else cfg.min_inliers

    def _debug(self, job: _Job, img, result, published: bool, why: str) -> None:
        """~/debug_image, only while someone subscribes: the query with its inliers and the
        verdict."""
        pub = self._debug_pub
        if pub is None or pub.get_subscription_count() == 0:
            return
        cell = getattr(result, "cell", "")
        lines = [f"{result.inliers} inliers" + (f", cell {cell}" if cell else ""), why]
        rgb = debug_image.draw(img, getattr(result, "inlier_px", None), lines, published)
        pub.publish(debug_image.image_msg(rgb, job.msg.header))

    def _on_worker_error(self, exc: Exception) -> None:
        if self._active:
            self._fail(f"internal error: {type(exc).__name__}: {exc}")

    # ----- reporting -----
    def _warn(self, text: str) -> None:
        """Log a warning, at most once per log_throttle.PERIOD_S for each kind of message."""
        line = self._throttle.admit(text)
        if line is not None:
            self.get_logger().warning(line)

    def _reject(self, reason: str) -> None:
        self.stats.rejected(reason)
        self._warn(f"dropping image on {self._image_topic}: {reason}")

    def _fail(self, reason: str) -> None:
        self.stats.error(reason)
        self._warn(reason)

    def diagnostics(self) -> DiagnosticArray:
        """The /diagnostics message for the window since the last one (starts the next)."""
        worker, gate, localizer = self._worker, self._gate, self.localizer
        failure = f"{self.failed_step} failed: {self.last_failure}" if self.last_failure else ""
        site = getattr(localizer, "diagnostic_values", None)  # a site: active cell, loads
        extra = [*site(), ("prior_source", self._prior_source),
                 *((f"initialposes_{k}", str(v)) for k, v in self._initialpose_counts.items())
                 ] if site else []
        window = self.stats.window(worker.dropped if worker else 0)
        loss = self._loss_report
        extra = [("image_qos", self._qos_text("image")),
                 ("camera_info_qos", self._qos_text("camera_info")),
                 ("camera_info_rate_hz", f"{loss.info_rate_hz:.2f}" if loss else "n/a"),
                 ("images_lost_in_transport", str(loss.lost_total) if loss else "0"),
                 *extra]
        if loss is not None and loss.lossy and window.level < WARN:
            window = window._replace(level=WARN, message=(
                f"{window.message}; about {100 * loss.lost_fraction:.0f} % of the images are "
                "lost in transport"))
        return diagnostic_array(
            node_name=self.get_fully_qualified_name(),
            map_path=str(self.get_parameter("map_path").value), state=self.state,
            failure=failure, window=window,
            gate_counts=gate.counts if gate is not None else None,
            stamp=self.get_clock().now().to_msg(), extra=extra)

    def _publish_diagnostics(self) -> None:
        self._diag_pub.publish(self.diagnostics())

    def close(self) -> None:
        """Stop the worker (waits up to 2 s for a localization in progress) and answer any
        waiting relocalize request."""
        self._active = False
        if self._worker is not None:
            self._worker.stop(timeout=2.0)
        self._requests.cancel_all("the node is shutting down")

    def destroy_node(self):
        self.close()
        return super().destroy_node()


def main(argv=None) -> int:
    """Console script `acesel-localizer` / `ros2 run acesel_ros localizer`: this node in the
    process of ros/process.py."""
    return process.main(LocalizerNode, argv)


if __name__ == "__main__":
    sys.exit(main())
