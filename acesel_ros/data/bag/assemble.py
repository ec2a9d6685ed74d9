"""Frames from a scan: each image gets the pose at its stamp (images without one are skipped and
counted as `no_pose`), keyframes and the frame cap thin them, each keeps its camera, the depth
image nearest in time (within the gap) and lazy loaders; plus the summary of the read.

Frame.pose = T_world_body @ T_body_optical: the pose found is that of the frame the topic or
`tf_child` names, and the camera extrinsic is applied on the right.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import numpy as np

from ...core.errors import InputError
from ...core.frames import Frame
from .calibration import Calibration, nearest_index
from .keyframes import select_keyframes, spread
from .loaders import DepthLoader, ImageLoader
from .options import BagSource
from .poses import PoseLookup, TimeRange, format_range, pose_lookup
from .scan import DepthRecord, ImageRecord, Scan
from .store import BagMessageStore
from .topics import TopicPlan


@dataclass(frozen=True)
class PosedImage:
    """An image with its pose; `index` is its place among all images on the topic."""

    index: int
    record: ImageRecord
    pose: np.ndarray


@dataclass(frozen=True)
class Selection:
    """The images at each thinning step."""

    posed: list[PosedImage]
    keyframes: list[PosedImage]
    chosen: list[PosedImage]


def _where(path: Path, topic: str, t_ns: int) -> str:
    return f"{path.name}:{topic}@{t_ns / 1e9:.9f}"


def _pose_images(path: Path, src: BagSource, scan: Scan, lookup: PoseLookup) -> list[PosedImage]:
    E = src.extrinsic()
    gap = int(round(src.max_gap_s * 1e9))
    posed = []
    for i, rec in enumerate(scan.images):
        T = lookup.at(rec.stamp_ns, gap)
        if T is not None:
            posed.append(PosedImage(i, rec, T @ E))
    if posed:
        return posed
    images = TimeRange(scan.images[0].stamp_ns, scan.images[-1].stamp_ns)
    poses = lookup.time_range
    if poses is not None and not images.overlaps(poses):
        raise InputError(f"{path}: no overlap between image stamps {images} on "
                         f"{src.image_topic} and pose stamps {poses} ({lookup.description})")
    raise InputError(f"{path}: no image on {src.image_topic} has a pose within "
                     f"{src.label('max_gap_s')} {src.max_gap_s} s ({lookup.description}, "
                     f"stamps {format_range(poses)})")


def _select(src: BagSource, posed: list[PosedImage]) -> Selection:
    keep = select_keyframes([p.pose for p in posed], src.min_translation_m, src.min_rotation_deg)
    keyframes = [posed[k] for k in keep]
    chosen = [keyframes[k] for k in spread(len(keyframes), src.max_frames)]
    return Selection(posed, keyframes, chosen)


def _nearest_depth(depths: list[DepthRecord], times: list[int], t: int,
                   gap: int) -> Optional[DepthRecord]:
    if not times:
        return None
    j = nearest_index(times, t)
    return depths[j] if abs(times[j] - t) <= gap else None


def _frame_warning(src: BagSource, scan: Scan) -> Optional[str]:
    """Hint when the pose seems to be of a body frame rather than the camera optical frame."""
    if src.camera_extrinsic is not None or not scan.images:
        return None
    cam = scan.images[0].frame_id.lstrip("/")
    if src.tf_child and cam and cam != src.tf_child.lstrip("/") and cam in scan.tf.frames():
        label = src.label("tf_child")
        return (f"images are in frame '{cam}' but {label} is '{src.tf_child}'; if that is not "
                f"the camera optical frame, use {label} {cam}")
    return None


def assemble(path: Path, src: BagSource, plan: TopicPlan, scan: Scan,
             store: BagMessageStore) -> tuple[list[Frame], dict]:
    """(frames, summary) of one read."""
    if not scan.images:
        raise InputError(f"{path}: image topic {src.image_topic} has no messages")
    lookup = pose_lookup(path, src, scan)
    sel = _select(src, _pose_images(path, src, scan, lookup))
    calib = Calibration(path, src, plan.camera_info_topic, scan.infos)
    gap = int(round(src.max_gap_s * 1e9))
    depth_times = [d.stamp_ns for d in scan.depths]
    frames: list[Frame] = []
    n_depth = n_undistorted = 0
    for p in sel.chosen:
        rec = p.record
        camera = calib.camera_at(rec.stamp_ns)
        n_undistorted += camera.distorted
        where = _where(path, src.image_topic, rec.stamp_ns)
        depth = _nearest_depth(scan.depths, depth_times, rec.stamp_ns, gap)
        load_depth = None
        if depth is not None:
            load_depth = DepthLoader(store, depth.ref, _where(path, plan.depth_topic,
                                                              depth.stamp_ns), camera, rec.size)
            n_depth += 1
        frames.append(Frame(name=f"frame{p.index:06d}", K=np.array(camera.K, dtype=np.float64),
                            pose=p.pose, load_image=ImageLoader(store, rec.ref, where, camera),
                            load_depth=load_depth, source=where, stamp=rec.stamp_ns / 1e9))
    for p in sel.chosen:
        calib.check_size(p.record)
    return frames, _summary(src, scan, lookup, calib, sel, len(frames), n_depth, n_undistorted)


def _summary(src: BagSource, scan: Scan, lookup: PoseLookup, calib: Calibration,
             sel: Selection, used: int, n_depth: int, n_undistorted: int) -> dict:
    images = TimeRange(scan.images[0].stamp_ns, scan.images[-1].stamp_ns)
    summary = {
        "image_topic": src.image_topic,
        "pose_source": lookup.description,
        "intrinsics": calib.description,
        "images": len(scan.images),
        "no_pose": len(scan.images) - len(sel.posed),
        "dropped_keyframe": len(sel.posed) - len(sel.keyframes),
        "dropped_cap": len(sel.keyframes) - len(sel.chosen),
        "used": used,
        "image_stamps": str(images),
        "pose_stamps": format_range(lookup.time_range),
        "invalid_pose_samples": scan.bad_poses,
        "undistorted": n_undistorted,
    }
    if src.depth_topic:
        summary.update({"depth_topic": src.depth_topic, "with_depth": n_depth,
                        "no_depth": used - n_depth})
    warning = _frame_warning(src, scan)
    if warning:
        summary["warning"] = warning
    return summary
