"""The localizer's process: the command line (`--help`, `--ros-args`), rclpy start-up,
autostart (configure + activate), spinning until SIGINT/SIGTERM or the node is finalized, and
an exit that skips the interpreter's teardown.

The node class comes in as `make_node` (ros/localizer_node.py passes itself), so that this
module and the node import nothing of each other: what this module uses of a node is
`ManagedNode`."""
from __future__ import annotations

import os
import sys
from typing import Any, Callable, Optional, Protocol

import rclpy
from rclpy.exceptions import InvalidHandle
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.lifecycle import TransitionCallbackReturn

from ..core.errors import InputError
from .node_config import PARAMS, check_value

PROG = "acesel-localizer"
SUCCESS = TransitionCallbackReturn.SUCCESS

USAGE = f"""usage: {PROG} [--ros-args -p NAME:=VALUE ... -r FROM:=TO ...]
       ros2 run acesel_ros localizer --ros-args -p map_path:=MAP.acesel

Localizes camera images against an acesel map and publishes the poses (see docs/ros_node.md).
A managed (lifecycle) node; autostart:=false leaves it unconfigured for a lifecycle manager.
Subscribes: image (sensor_msgs/Image), camera_info (sensor_msgs/CameraInfo), with a site
initialpose (PoseWithCovarianceStamped: the site's pose prior).
Publishes: pose (PoseStamped), pose_with_covariance (PoseWithCovarianceStamped),
initialpose (PoseWithCovarianceStamped, on ~/relocalize), /diagnostics.
Services: ~/relocalize (std_srvs/Trigger), the lifecycle services (~/change_state, ...).
Parameters (defaults as in config/localizer.yaml):
""" + "\n".join(f"  {s.name} (default {s.default!r}): {s.description}" for s in PARAMS)


class ManagedNode(Protocol):
    """What `run` and `autostart_node` use of the node: an rclpy lifecycle node that says
    whether it is finalized and why its last transition failed."""
    quiet_failures: bool
    last_failure: str

    @property
    def finalized(self) -> bool: ...
    def get_parameter(self, name: str) -> Any: ...
    def get_logger(self) -> Any: ...
    def trigger_configure(self) -> Any: ...
    def trigger_activate(self) -> Any: ...
    def destroy_node(self) -> None: ...


NodeFactory = Callable[[], ManagedNode]


def _error(text: str) -> int:
    print(f"{PROG}: error: {text}", file=sys.stderr)
    return 2


def run(make_node: NodeFactory, argv=None) -> int:
    """Run the node until SIGINT/SIGTERM or it is finalized (the lifecycle `shutdown`, or
    error processing that failed). argv excludes the program name (None: sys.argv[1:]).
    Returns the exit status: 0 clean shutdown, 2 bad parameters or map when autostart's
    configure fails (with autostart false, a failed configure is a FAILED transition and the
    node stays up, unconfigured)."""
    args = [PROG] + list(sys.argv[1:] if argv is None else argv)
    try:
        user_args = rclpy.utilities.remove_ros_args(args)[1:]
    except Exception as exc:  # noqa: BLE001 - malformed --ros-args
        return _error(str(exc))
    if user_args and user_args[0] in ("-h", "--help"):
        try:
            print(USAGE, flush=True)
        except BrokenPipeError:  # `--help | head`: the reader left, nothing more to say
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())
        return 0
    if user_args:
        return _error(f"unexpected arguments {' '.join(user_args)} "
                      "(parameters go after --ros-args as -p NAME:=VALUE)")
    try:
        rclpy.init(args=args)
    except Exception as exc:  # noqa: BLE001 - e.g. a bad ROS argument
        return _error(' '.join(str(exc).split()))
    node = None
    try:
        node = make_node()
        try:
            autostart = check_value("autostart", node.get_parameter("autostart").value)
        except InputError as exc:
            return _error(str(exc))
        if autostart:
            reason = autostart_node(node)
            if reason:
                return _error(reason)
        else:
            node.get_logger().info("unconfigured, waiting for a lifecycle manager "
                                   "(autostart is false)")
        # One thread: it takes each sample as soon as it is ready and runs the callback at
        # once (they only count and hand over; inference has a thread of its own, and
        # ~/relocalize waits as a coroutine). A MultiThreadedExecutor, measured side by side
        # on 640x480 at 15-30 Hz, spun its own thread at a full core and starved the
        # inference thread of the GIL: 0.75-2.5 localizations a second against 5.
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        spin_until_finalized(executor, node, rclpy.ok)
        executor.shutdown(timeout_sec=2.0)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


def spin_until_finalized(executor, node, ok: Callable[[], bool]) -> None:
    """Spin while `ok()` and the node is not finalized. A subscription that a callback
    destroys (the inputs' QoS following the publishers, a lifecycle transition) while this
    thread adds it to the next wait set makes rclpy raise InvalidHandle here, before any
    callback was taken: the executor then builds its wait set again."""
    while ok() and not node.finalized:
        try:
            executor.spin_once(timeout_sec=0.2)
        except InvalidHandle:
            continue


def autostart_node(node: ManagedNode) -> Optional[str]:
    """configure + activate; the one-line reason if either fails (None when active). The
    reason is returned, not logged, so that the caller's error line is the only one."""
    node.quiet_failures = True
    try:
        if node.trigger_configure() != SUCCESS:
            return node.last_failure or "configure failed"
        if node.trigger_activate() != SUCCESS:
            return f"activate failed: {node.last_failure}" if node.last_failure \
                else "activate failed"
    finally:
        node.quiet_failures = False
    return None


def main(make_node: NodeFactory, argv=None) -> int:
    """`run`; run as a program (argv None), the process then ends at once, without the
    interpreter's teardown: by then the node is destroyed and ROS is shut down, and tearing
    torch down alone can take several seconds on a busy machine, which would break "SIGINT ->
    exit within 5 s"."""
    rc = run(make_node, argv)
    if argv is None and "torch" in sys.modules:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(rc)
    return rc
