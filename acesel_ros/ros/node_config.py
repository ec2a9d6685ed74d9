"""The localizer node's parameters: names, defaults (= config/localizer.yaml; the site_* ones
from site/options.SiteOptions), descriptions, a check per parameter, and validation into a
NodeConfig. No rclpy import (nor torch), so it is testable anywhere.

Parameters marked `runtime` may change in any lifecycle state (`ros2 param set`); the others
are read by `configure` and may be changed only while the node is unconfigured."""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable, Mapping, Optional

from ..core.alignment import Similarity
from ..core.covariance import CovariancePolicy
from ..core.errors import InputError
from ..core.gating import GateConfig
from ..site.options import SiteOptions

SITE_DEFAULTS = SiteOptions()  # the site_* parameters' defaults

DEVICES = ("auto", "cpu", "cuda")
TRANSPORTS = ("raw", "compressed")
IMAGE_QOS = ("auto", "sensor_data", "reliable")  # ros/image_qos.py
IDENTITY_POSE = [0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]


def _str(name, v) -> str:
    if isinstance(v, (bool, list, tuple)) or v is None:
        raise InputError(f"parameter {name} must be a string, got {v!r}")
    return str(v).strip()  # a path like 2024 arrives as an integer


def _int(name, v, lo=0) -> int:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) \
            or int(v) != v or v < lo:
        raise InputError(f"parameter {name} must be an integer >= {lo}, got {v!r}")
    return int(v)


def _float(name, v, lo=0.0, strict=False) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) \
            or v < lo or (strict and v <= lo):
        raise InputError(f"parameter {name} must be a number {'>' if strict else '>='} "
                         f"{lo:g}, got {v!r}")
    return float(v)


def _count(name, v) -> int:
    return _int(name, v, 1)


def _positive(name, v) -> float:
    return _float(name, v, 0.0, strict=True)


def _bool(name, v) -> bool:
    if isinstance(v, bool):
        return v
    if isinstance(v, str) and v.lower() in ("true", "false"):
        return v.lower() == "true"
    raise InputError(f"parameter {name} must be true or false, got {v!r}")


def _choice(choices):
    def check(name, v) -> str:
        s = _str(name, v)
        if s not in choices:
            raise InputError(f"parameter {name} must be one of {', '.join(choices)}, got {s!r}")
        return s
    return check


def _pose7(name, v) -> tuple:
    """[x, y, z, qw, qx, qy, qz]: 7 finite numbers, a non-zero quaternion."""
    if isinstance(v, (str, bytes)) or not hasattr(v, "__len__") or len(v) != 7 \
            or any(isinstance(x, bool) or not isinstance(x, (int, float)) for x in v):
        raise InputError(f"parameter {name} must be 7 numbers [x, y, z, qw, qx, qy, qz], "
                         f"got {list(v) if hasattr(v, '__iter__') else v!r}")
    t = tuple(float(x) for x in v)
    if not all(math.isfinite(x) for x in t) or math.sqrt(sum(x * x for x in t[3:])) < 1e-9:
        raise InputError(f"parameter {name} needs finite values and a non-zero quaternion, "
                         f"got {list(t)}")
    return t


@dataclass(frozen=True)
class ParamSpec:
    name: str
    default: Any
    description: str
    check: Callable[[str, Any], Any]
    runtime: bool = False  # may be changed in any state (ros2 param set)


PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec("map_path", "", "Map file (.acesel) or site folder made by acesel-map. Required "
              "to configure.", _str),
    ParamSpec("encoder_path", "", "Encoder weights file; empty = the encoder the map names / the "
              "built-in one.", _str),
    ParamSpec("map_frame", "map", "frame_id of the published poses (REP 105 map frame).", _str),
    ParamSpec("min_inliers", 100, "RANSAC inlier count a pose needs to be published.", _int),
    ParamSpec("device", "auto", "Inference device: auto, cpu or cuda.", _choice(DEVICES)),
    ParamSpec("max_rate_hz", 5.0, "Most localizations per second; 0 = as fast as possible. "
              "The newest image is used, older ones are dropped.", _float, runtime=True),
    ParamSpec("publish_initialpose", False, "Also publish the first confident pose after each "
              "activation on initialpose (base frame pose; needs base_frame).", _bool,
              runtime=True),
    ParamSpec("image_height", 0, "Height in pixels the model runs at (images are resized, K "
              "scaled); 0 = the map's own.", _int),
    ParamSpec("base_frame", "", "If set, publish the pose of this frame (e.g. base_link) "
              "instead of the camera optical frame, using camera_to_base. Required for "
              "initialpose.", _str),
    ParamSpec("camera_to_base", list(IDENTITY_POSE), "Camera optical frame pose in base_frame: "
              "[x, y, z, qw, qx, qy, qz] (metres; quaternion w first).", _pose7),
    ParamSpec("image_transport", "raw", "raw: subscribe sensor_msgs/Image on 'image'; "
              "compressed: sensor_msgs/CompressedImage on '<image>/compressed'.",
              _choice(TRANSPORTS)),
    ParamSpec("image_qos", "auto", "QoS of the image and camera_info subscriptions: auto "
              "(reliable when every publisher offers reliable, else best effort; checked "
              "again as publishers come and go), sensor_data (best effort) or reliable. "
              "qos_overrides.<topic>.subscription.* parameters win.", _choice(IMAGE_QOS)),
    ParamSpec("autostart", True, "Configure and activate by itself at start-up (a failure "
              "exits with status 2); false = stay unconfigured for a lifecycle manager.", _bool),
    ParamSpec("relocalize_timeout_s", 5.0, "How long a ~/relocalize request waits for a pose "
              "that passes the gate.", _positive, runtime=True),
    ParamSpec("map_alignment", list(IDENTITY_POSE), "The acesel map frame's pose in map_frame: "
              "[x, y, z, qw, qx, qy, qz], applied to every output pose (acesel-align "
              "computes it).", _pose7),
    ParamSpec("map_alignment_scale", 1.0, "Scale of the map alignment (map_frame metres per "
              "acesel map unit; 1 for a metric map).", _positive),
    ParamSpec("covariance_scale", 1.0, "Factor on the solver's covariance sigma^2 (J^T J)^-1.",
              _positive, runtime=True),
    ParamSpec("min_position_std_m", 0.0, "Floor of each position standard deviation (m) in "
              "the published covariance.", _float, runtime=True),
    ParamSpec("min_rotation_std_deg", 0.0, "Floor of each rotation standard deviation (deg) "
              "in the published covariance.", _float, runtime=True),
    ParamSpec("gate_min_inliers", 0, "Sequence gate: accept frames down to this many inliers "
              "when they agree with the recent track; 0 = off.", _int),
    ParamSpec("gate_max_jump_m", 0.5, "Sequence gate: agreement bound on position change per "
              "second elapsed (at least one second's worth).", _positive),
    ParamSpec("gate_max_jump_deg", 10.0, "Sequence gate: agreement bound on rotation change per "
              "second elapsed (at least one second's worth).", _positive),
    ParamSpec("gate_confirm_frames", 0, "Sequence gate: hold a jump until this many "
              "consecutive confident frames agree with each other; 0 = publish jumps at once.",
              _int),
    ParamSpec("site_max_loaded_cells", SITE_DEFAULTS.max_loaded_cells, "Site map_path: most "
              "cell maps held in memory at once (the least recently used is freed).", _count),
    ParamSpec("site_cells_per_query", SITE_DEFAULTS.cells_per_query, "Site map_path: most "
              "cells one query runs (around the prior, or the best retrieved).", _count),
    ParamSpec("site_prior_margin_m", SITE_DEFAULTS.prior_margin_m, "Site map_path: a cell is "
              "around the prior when its mapping cameras' bounds, grown by this many metres, "
              "contain it.", _float),
    ParamSpec("site_stop_inliers", SITE_DEFAULTS.stop_inliers, "Site map_path: a cell's pose "
              "with this many inliers ends the query (a weaker confident pose lets the next "
              "chosen cell run).", _count),
    ParamSpec("site_cells_per_frame", SITE_DEFAULTS.cells_per_frame, "Site map_path: most "
              "cells a frame runs in all; where they find no pose the next frame goes on with "
              "retrieval (bounds a frame's latency); 0 = up to site_cells_per_query around the "
              "prior and as many by retrieval.", _int),
    ParamSpec("site_cell_heads", SITE_DEFAULTS.cell_heads, "Site map_path: a cell whose scene "
              "memory finds no pose also runs its heads (slower failing cells).", _bool),
)
SPECS = {p.name: p for p in PARAMS}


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
    image_qos: str
    autostart: bool
    relocalize_timeout_s: float
    alignment: Similarity
    covariance: CovariancePolicy
    gate: GateConfig
    site: SiteOptions = SiteOptions()


def defaults() -> dict:
    return {p.name: p.default for p in PARAMS}


def check_value(name: str, value) -> Any:
    """One parameter's own check (type and range); returns the coerced value or raises."""
    spec = SPECS.get(name)
    if spec is None:
        raise InputError(f"unknown parameter {name}")
    return spec.check(name, value)


def check_runtime(name: str, value) -> Any:
    """Validate one runtime-changeable parameter; returns the coerced value or raises."""
    spec = SPECS.get(name)
    if spec is None or not spec.runtime:
        raise InputError(f"parameter {name} cannot be changed while the node is configured")
    return spec.check(name, value)


def check_initialpose(publish_initialpose: bool, base_frame: str) -> None:
    """publish_initialpose needs base_frame: raises InputError (one line) otherwise. Checked
    by `configure` and, while configured, when publish_initialpose is set at run time."""
    if publish_initialpose and not base_frame:
        raise InputError("parameter publish_initialpose needs base_frame (and camera_to_base):"
                         " initialpose carries the robot base's pose, not the camera's")


def covariance_policy(values: Mapping[str, Any]) -> CovariancePolicy:
    return CovariancePolicy(values["covariance_scale"], values["min_position_std_m"],
                            values["min_rotation_std_deg"])


def parse_config(values: Mapping[str, Any]) -> NodeConfig:
    """Validate parameter values (missing names take their defaults) into a NodeConfig.

    Raises InputError with one line naming the parameter.
    """
    raw = {**defaults(), **dict(values)}
    v = {p.name: p.check(p.name, raw[p.name]) for p in PARAMS}
    if not v["map_path"]:
        raise InputError("parameter map_path is required "
                         "(--ros-args -p map_path:=/path/to/scene.acesel)")
    if not v["map_frame"]:
        raise InputError("parameter map_frame must not be empty")
    check_initialpose(v["publish_initialpose"], v["base_frame"])
    if v["gate_min_inliers"] > v["min_inliers"]:
        raise InputError(f"parameter gate_min_inliers ({v['gate_min_inliers']}) must not "
                         f"exceed min_inliers ({v['min_inliers']})")
    alignment = Similarity.from_params(v["map_alignment"], v["map_alignment_scale"])
    gate = GateConfig(min_inliers=v["min_inliers"], low_inliers=v["gate_min_inliers"],
                      max_jump_m=v["gate_max_jump_m"], max_jump_deg=v["gate_max_jump_deg"],
                      confirm_frames=v["gate_confirm_frames"])
    return NodeConfig(
        map_path=v["map_path"],
        encoder_path=v["encoder_path"] or None,
        map_frame=v["map_frame"],
        min_inliers=v["min_inliers"],
        device=v["device"],
        max_rate_hz=v["max_rate_hz"],
        publish_initialpose=v["publish_initialpose"],
        image_height=v["image_height"] or None,
        base_frame=v["base_frame"],
        camera_to_base=v["camera_to_base"],
        image_transport=v["image_transport"],
        image_qos=v["image_qos"],
        autostart=v["autostart"],
        relocalize_timeout_s=v["relocalize_timeout_s"],
        alignment=alignment,
        covariance=covariance_policy(v),
        gate=gate,
        site=SiteOptions(v["site_max_loaded_cells"], v["site_cells_per_query"],
                         v["site_prior_margin_m"], v["site_stop_inliers"],
                         v["site_cells_per_frame"], v["site_cell_heads"]),
    )
