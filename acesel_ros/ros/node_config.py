"""The localizer node's parameters: names, defaults (= config/localizer.yaml), descriptions,
and validation into a NodeConfig. No rclpy import, so it is testable anywhere."""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping, Optional

from ..core.errors import InputError


@dataclass(frozen=True)
class ParamSpec:
    name: str
    default: Any
    description: str
    runtime: bool = False  # may be changed while the node runs (ros2 param set)


PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec("map_path", "", "Map file made by acesel-map (.acesel). Required."),
    ParamSpec("encoder_path", "", "Encoder weights file; empty = the encoder the map names / the "
              "built-in one."),
    ParamSpec("map_frame", "map", "frame_id of the published poses (REP 105 map frame)."),
    ParamSpec("min_inliers", 100, "RANSAC inlier count a pose needs to be published."),
    ParamSpec("device", "auto", "Inference device: auto, cpu or cuda."),
    ParamSpec("max_rate_hz", 5.0, "Most localizations per second; 0 = as fast as possible. "
              "The newest image is used, older ones are dropped.", runtime=True),
    ParamSpec("publish_initialpose", False, "Also publish the first confident pose to "
              "/initialpose (e.g. to initialise AMCL); set base_frame for that.", runtime=True),
    ParamSpec("image_height", 0, "Height in pixels the model runs at (images are resized, K "
              "scaled); 0 = the map's own."),
    ParamSpec("base_frame", "", "If set, publish the pose of this frame (e.g. base_link) "
              "instead of the camera optical frame, using camera_to_base."),
    ParamSpec("camera_to_base", [0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0], "Camera optical frame "
              "pose in base_frame: [x, y, z, qw, qx, qy, qz] (metres; quaternion w first)."),
    ParamSpec("image_transport", "raw", "raw: subscribe sensor_msgs/Image on 'image'; "
              "compressed: sensor_msgs/CompressedImage on '<image>/compressed'."),
)

DEVICES = ("auto", "cpu", "cuda")
TRANSPORTS = ("raw", "compressed")


@dataclass(frozen=True)
class NodeConfig:
    map_path: str
    encoder_path: Optional[str]
    map_frame: str
    min_inliers: int
    device: str
    max_rate_hz: float
    publish_initialpose: bool
    image_height: Optional[int]
    base_frame: str
    camera_to_base: tuple
    image_transport: str


def defaults() -> dict:
    return {p.name: p.default for p in PARAMS}


def _str(name, v) -> str:
    if isinstance(v, (bool, list, tuple)) or v is None:
        raise InputError(f"parameter {name} must be a string, got {v!r}")
    return str(v)  # a path like 2024 arrives as an integer


def _int(name, v, lo=0) -> int:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) \
            or int(v) != v or v < lo:
        raise InputError(f"parameter {name} must be an integer >= {lo}, got {v!r}")
    return int(v)


def _float(name, v, lo=0.0) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < lo:
        raise InputError(f"parameter {name} must be a number >= {lo:g}, got {v!r}")
    return float(v)


def _bool(name, v) -> bool:
    if isinstance(v, bool):
        return v
    if isinstance(v, str) and v.lower() in ("true", "false"):
        return v.lower() == "true"
    raise InputError(f"parameter {name} must be true or false, got {v!r}")


def _choice(name, v, choices) -> str:
    s = _str(name, v)
    if s not in choices:
        raise InputError(f"parameter {name} must be one of {', '.join(choices)}, got {s!r}")
    return s


def check_runtime(name: str, value) -> Any:
    """Validate one runtime-changeable parameter; returns the coerced value or raises."""
    if name == "max_rate_hz":
        return _float(name, value)
    if name == "publish_initialpose":
        return _bool(name, value)
    raise InputError(f"parameter {name} cannot be changed while the node runs")


def parse_config(values: Mapping[str, Any]) -> NodeConfig:
    """Validate parameter values (missing names take their defaults) into a NodeConfig.

    Raises InputError with one line naming the parameter.
    """
    v = {**defaults(), **dict(values)}
    map_path = _str("map_path", v["map_path"]).strip()
    if not map_path:
        raise InputError("parameter map_path is required "
                         "(--ros-args -p map_path:=/path/to/scene.acesel)")
    encoder = _str("encoder_path", v["encoder_path"]).strip() or None
    map_frame = _str("map_frame", v["map_frame"]).strip()
    if not map_frame:
        raise InputError("parameter map_frame must not be empty")
    c2b = v["camera_to_base"]
    if isinstance(c2b, (str, bytes)) or not hasattr(c2b, "__len__") or len(c2b) != 7 \
            or any(isinstance(x, bool) or not isinstance(x, (int, float)) for x in c2b):
        raise InputError("parameter camera_to_base must be 7 numbers [x, y, z, qw, qx, qy, qz],"
                         f" got {c2b!r}")
    c2b = tuple(float(x) for x in c2b)
    if not all(math.isfinite(x) for x in c2b) or math.sqrt(sum(x * x for x in c2b[3:])) < 1e-9:
        raise InputError(f"parameter camera_to_base needs finite values and a non-zero "
                         f"quaternion, got {list(c2b)}")
    height = _int("image_height", v["image_height"])
    return NodeConfig(
        map_path=map_path,
        encoder_path=encoder,
        map_frame=map_frame,
        min_inliers=_int("min_inliers", v["min_inliers"]),
        device=_choice("device", v["device"], DEVICES),
        max_rate_hz=_float("max_rate_hz", v["max_rate_hz"]),
        publish_initialpose=_bool("publish_initialpose", v["publish_initialpose"]),
        image_height=height or None,
        base_frame=_str("base_frame", v["base_frame"]).strip(),
        camera_to_base=c2b,
        image_transport=_choice("image_transport", v["image_transport"], TRANSPORTS),
    )
