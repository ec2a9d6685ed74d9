"""Command-line flags for bag input (acesel-map, acesel-export, acesel-evaluate): the flags,
BagSource from them, and the summary lines a bag read prints."""
from __future__ import annotations

import argparse

from ..core.errors import InputError
from ..data.bag.options import BagSource
from ..data.bag.source import is_bag

BAG_FLAGS = ("image_topic", "camera_info_topic", "intrinsics", "pose_topic", "tf_parent",
             "tf_child", "camera_extrinsic", "depth_topic")
# BagSource field -> the flag that sets it (so that library messages name the flag)
FLAG_LABELS = {name: "--" + name.replace("_", "-") for name in BAG_FLAGS}
FLAG_LABELS.update({"max_gap_s": "--max-gap", "min_translation_m": "--min-translation",
                    "min_rotation_deg": "--min-rotation", "max_frames": "--max-frames"})


def add_bag_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    g = parser.add_argument_group(
        "bag input (rosbag2 folder, .mcap or .db3 file, or ROS 1 .bag)",
        "Poses come from --pose-topic, or from TF between --tf-parent and --tf-child. "
        "The pose must be that of the camera optical frame (z forward, x right, y down), or "
        "give --camera-extrinsic for a body frame. See docs/frames.md.")
    g.add_argument("--image-topic", metavar="T", help="sensor_msgs/Image or CompressedImage topic")
    g.add_argument("--camera-info-topic", metavar="T",
                   help="sensor_msgs/CameraInfo topic (default: the image topic's sibling "
                        "camera_info)")
    g.add_argument("--intrinsics", metavar="FX,FY,CX,CY",
                   help="pinhole intrinsics of undistorted images, instead of camera info")
    g.add_argument("--pose-topic", metavar="T",
                   help="PoseStamped, PoseWithCovarianceStamped, TransformStamped or Odometry")
    g.add_argument("--tf-parent", metavar="F", help="world frame of the TF chain (e.g. map)")
    g.add_argument("--tf-child", metavar="F",
                   help="camera optical frame (or a body frame with --camera-extrinsic)")
    g.add_argument("--camera-extrinsic", metavar="X,Y,Z,QW,QX,QY,QZ",
                   help="pose of the camera optical frame in the pose's (body) frame; "
                        "quaternion w first; or 16 numbers of a row-major 4x4 (write "
                        "--camera-extrinsic=-0.1,... when the first number is negative)")
    g.add_argument("--depth-topic", metavar="T",
                   help="aligned depth images, 16UC1 millimetres or 32FC1 metres")
    g.add_argument("--max-gap", type=float, default=0.1, metavar="S",
                   help="max seconds between an image and the pose samples used (default 0.1)")
    g.add_argument("--min-translation", type=float, default=0.0, metavar="M",
                   help="keyframes: min metres moved since the last frame used (default 0: off)")
    g.add_argument("--min-rotation", type=float, default=0.0, metavar="DEG",
                   help="keyframes: min degrees turned since the last frame used (default 0: off)")
    g.add_argument("--max-frames", type=int, default=None, metavar="N",
                   help="use at most N frames, evenly spread over the bag")
    return parser


def _numbers(text, counts: tuple[int, ...], flag: str):
    if text is None:
        return None
    try:
        vals = [float(v) for v in str(text).replace(" ", ",").split(",") if v]
    except ValueError:
        raise InputError(f"{flag}: expected comma-separated numbers, got '{text}'") from None
    if len(vals) not in counts:
        raise InputError(f"{flag}: expected {' or '.join(map(str, counts))} numbers, got "
                         f"{len(vals)} ('{text}')")
    return vals


def bag_flags_given(args) -> list[str]:
    """Names of bag-only flags set on `args` (to refuse them for non-bag inputs)."""
    return [FLAG_LABELS[f] for f in BAG_FLAGS if getattr(args, f, None)]


def bag_source_from_args(path, args) -> BagSource:
    """A validated BagSource from parsed flags; InputError on bad or conflicting flags."""
    if not is_bag(path):
        raise InputError(f"{path}: not a bag (expected a .bag, .mcap or .db3 file, or a rosbag2 "
                         "folder with metadata.yaml)")
    if not getattr(args, "image_topic", None):
        raise InputError(f"{path}: bag input needs --image-topic")
    src = BagSource(
        path=path,
        image_topic=args.image_topic,
        camera_info_topic=getattr(args, "camera_info_topic", None),
        intrinsics=_numbers(getattr(args, "intrinsics", None), (4,), "--intrinsics"),
        pose_topic=getattr(args, "pose_topic", None),
        tf_parent=getattr(args, "tf_parent", None),
        tf_child=getattr(args, "tf_child", None),
        camera_extrinsic=_numbers(getattr(args, "camera_extrinsic", None), (7, 16),
                                  "--camera-extrinsic"),
        depth_topic=getattr(args, "depth_topic", None),
        max_gap_s=float(getattr(args, "max_gap", 0.1)),
        min_translation_m=float(getattr(args, "min_translation", 0.0)),
        min_rotation_deg=float(getattr(args, "min_rotation", 0.0)),
        max_frames=getattr(args, "max_frames", None),
        labels=FLAG_LABELS,
    )
    src.validate()
    return src


def format_summary(summary: dict) -> str:
    """Human-readable lines of a bag read's summary (read_bag_frames)."""
    s = summary
    lines = [f"bag {s.get('bag')} ({s.get('format')}): {s['used']} frames used of {s['images']} "
             f"images on {s['image_topic']}",
             f"  poses: {s['pose_source']}; stamps {s['pose_stamps']} (images {s['image_stamps']})",
             f"  skipped: {s['no_pose']} without a pose within the gap, {s['dropped_keyframe']} "
             f"below keyframe motion, {s['dropped_cap']} over --max-frames",
             f"  intrinsics: {s['intrinsics']}" + ("; undistorted" if s.get("undistorted") else "")]
    if "depth_topic" in s:
        lines.append(f"  depth: {s['depth_topic']}: {s['with_depth']} frames with depth, "
                     f"{s['no_depth']} without")
    if s.get("warning"):
        lines.append(f"  warning: {s['warning']}")
    return "\n".join(lines)
