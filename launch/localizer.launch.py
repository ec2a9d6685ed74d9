"""Launch the acesel_ros `localizer` node (docs/ros_node.md).

    ros2 launch acesel_ros localizer.launch.py map_path:=/maps/scene.acesel
    ros2 launch acesel_ros localizer.launch.py namespace:=robot1 params_file:=/cfg/loc.yaml \
        image:=/camera/color/image_raw camera_info:=/camera/color/camera_info
    ros2 launch acesel_ros localizer.launch.py map_path:=... autostart:=false   # under Nav2

Arguments:
  namespace    the node's namespace (default: none); topics and ~/relocalize follow it
  params_file  a params file (default: the installed share/acesel_ros/config/localizer.yaml)
  map_path     overrides the file's map_path when not empty
  autostart    overrides the file's autostart when not empty ("false" for a lifecycle manager)
  image, camera_info   what the node's `image` and `camera_info` are remapped to
  fastdds_profile      a Fast DDS XML profile for the node's process (FASTRTPS_DEFAULT_PROFILES_FILE);
                       "shm" = the installed config/fastdds_shm.xml (32 MB shared-memory
                       segment); default: none
  fastdds_transports   FASTDDS_BUILTIN_TRANSPORTS for the node, e.g. LARGE_DATA; default: none
  (the camera driver needs the same setting: docs/ros_node.md, "Transport")

The params file is read here rather than handed to the node: its `localizer:` entry would match
only a node in the root namespace, so entries `/**`, `localizer`, `/localizer` and the node's
full name (`/<namespace>/localizer`) are merged in that order (later ones win) and passed as
parameters, whatever the namespace.
"""
from __future__ import annotations

import os

PACKAGE = "acesel_ros"
EXECUTABLE = "localizer"
NODE_NAME = "localizer"
DEFAULT_PARAMS = os.path.join("config", "localizer.yaml")  # under the package's share dir
SHM_PROFILE = os.path.join("config", "fastdds_shm.xml")  # ditto
TRANSPORTS = ("", "DEFAULT", "UDPv4", "SHM", "LARGE_DATA", "NONE")


def dds_env(share: str, profile: str = "", transports: str = "") -> dict:
    """The node process's Fast DDS environment for the launch arguments fastdds_profile
    ("shm": the shipped profile, or a file) and fastdds_transports. Raises ValueError on an
    unknown transport set or a profile file that does not exist."""
    env = {}
    if profile:
        path = os.path.join(share, SHM_PROFILE) if profile == "shm" else profile
        if not os.path.isfile(path):
            raise ValueError(f"fastdds_profile: {path}: no such file")
        env["FASTRTPS_DEFAULT_PROFILES_FILE"] = path
    if transports:
        if transports not in TRANSPORTS:
            raise ValueError(f"fastdds_transports must be one of {', '.join(TRANSPORTS[1:])}, "
                             f"got {transports!r}")
        env["FASTDDS_BUILTIN_TRANSPORTS"] = transports
    return env


def node_parameters(params_file: str, namespace: str = "", map_path: str = "",
                    autostart: str = "") -> dict:
    """The node's parameters: the params file's entries for this node (see above) with the
    map_path / autostart overrides. Raises ValueError on a file that is no params file."""
    import yaml

    with open(params_file) as f:
        doc = yaml.safe_load(f) or {}
    if not isinstance(doc, dict):
        raise ValueError(f"{params_file}: not a ROS 2 params file (no mapping at the top)")
    ns = namespace.strip("/")
    full = "/" + (f"{ns}/" if ns else "") + NODE_NAME
    params: dict = {}
    for key in ("/**", NODE_NAME, "/" + NODE_NAME, full.lstrip("/"), full):
        entry = doc.get(key)
        if isinstance(entry, dict) and isinstance(entry.get("ros__parameters"), dict):
            params.update(entry["ros__parameters"])
    if map_path:
        params["map_path"] = map_path
    if autostart:
        if autostart.lower() not in ("true", "false"):
            raise ValueError(f"autostart must be true or false, got {autostart!r}")
        params["autostart"] = autostart.lower() == "true"
    return params


def generate_launch_description():
    from ament_index_python.packages import get_package_share_directory
    from launch import LaunchDescription
    from launch.actions import DeclareLaunchArgument, OpaqueFunction
    from launch.substitutions import LaunchConfiguration
    from launch_ros.actions import Node

    share = get_package_share_directory(PACKAGE)
    default_params = os.path.join(share, DEFAULT_PARAMS)
    args = [
        DeclareLaunchArgument("namespace", default_value="",
                              description="namespace of the localizer node"),
        DeclareLaunchArgument("params_file", default_value=default_params,
                              description="ROS 2 params file for the node"),
        DeclareLaunchArgument("map_path", default_value="",
                              description="map file (.acesel); empty = the params file's"),
        DeclareLaunchArgument("autostart", default_value="",
                              description="true/false; empty = the params file's (default true)"),
        DeclareLaunchArgument("image", default_value="image",
                              description="image topic the node subscribes"),
        DeclareLaunchArgument("camera_info", default_value="camera_info",
                              description="camera_info topic the node subscribes"),
        DeclareLaunchArgument("fastdds_profile", default_value="",
                              description="Fast DDS XML profile for the node ('shm': the "
                              "shipped large shared-memory one); empty = none"),
        DeclareLaunchArgument("fastdds_transports", default_value="",
                              description="FASTDDS_BUILTIN_TRANSPORTS for the node, e.g. "
                              "LARGE_DATA; empty = Fast DDS's default"),
    ]

    def make_node(context):
        def value(name):
            return LaunchConfiguration(name).perform(context)
        namespace = value("namespace")
        params = node_parameters(value("params_file"), namespace, value("map_path"),
                                 value("autostart"))
        env = dds_env(share, value("fastdds_profile"), value("fastdds_transports"))
        return [Node(package=PACKAGE, executable=EXECUTABLE, name=NODE_NAME,
                     namespace=namespace, parameters=[params], output="screen",
                     additional_env=env,
                     remappings=[("image", value("image")),
                                 ("camera_info", value("camera_info"))])]

    return LaunchDescription(args + [OpaqueFunction(function=make_node)])
