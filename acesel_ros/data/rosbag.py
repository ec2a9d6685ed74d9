"""Mapping frames from a ROS bag (rosbag2 sqlite3/mcap folder or file, or ROS 1 .bag).

Reads images (sensor_msgs/Image or CompressedImage), intrinsics (CameraInfo or given),
camera poses (a pose topic, or the TF chain between two frames) and optional aligned depth,
with `rosbags` only (no rclpy). One pass over the bag keeps just stamps and message
references; pixels are read back from the bag when a frame's `load_image()` is called.

Poses: image header stamps are matched to pose stamps by interpolation (linear translation,
SLERP rotation); both neighbouring pose samples must lie within `max_gap_s` of the image, or
the image is skipped (counted as `no_pose`). The pose found is that of the frame the topic or
`tf_child` names; `camera_extrinsic` (the camera optical frame's pose in that frame) is
applied on the right, so Frame.pose = T_world_body @ T_body_optical. See docs/frames.md.
"""
from __future__ import annotations

import bisect
import os
import threading
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Optional, Sequence

import cv2
import numpy as np

from ..core.errors import InputError
from ..core.frames import Frame
from ..core.geometry import intrinsics as make_K
from ..core.geometry import is_rigid, make_pose, quat_to_rotmat, valid_intrinsics
from . import ros_msgs as rm
from .keyframes import select_keyframes, spread
from .tf_buffer import TFBuffer, TFError, PoseTrack
from .undistort import Undistorter

TF_TOPICS = {"/tf": False, "/tf_static": True}
BAG_SUFFIXES = (".bag", ".mcap", ".db3")


@dataclass
class BagSource:
    """What to read from a bag. Exactly one pose source: `pose_topic`, or `tf_parent` with
    `tf_child`. `intrinsics` (fx, fy, cx, cy) overrides the camera info (images are then taken
    as undistorted). `camera_extrinsic`: 4x4, or (x, y, z, qw, qx, qy, qz), the pose of the
    camera optical frame in the pose's frame (body). Thresholds: metres, degrees, seconds."""

    path: Any
    image_topic: str
    camera_info_topic: Optional[str] = None
    intrinsics: Optional[Sequence[float]] = None
    pose_topic: Optional[str] = None
    tf_parent: Optional[str] = None
    tf_child: Optional[str] = None
    camera_extrinsic: Optional[Any] = None
    depth_topic: Optional[str] = None
    max_gap_s: float = 0.1
    min_translation_m: float = 0.0
    min_rotation_deg: float = 0.0
    max_frames: Optional[int] = None

    def validate(self) -> None:
        if not self.image_topic:
            raise InputError("an image topic is required (--image-topic)")
        has_topic = bool(self.pose_topic)
        has_tf = bool(self.tf_parent) or bool(self.tf_child)
        if has_topic and has_tf:
            raise InputError("give one pose source: --pose-topic or --tf-parent/--tf-child, not both")
        if not has_topic and not has_tf:
            raise InputError("a pose source is required: --pose-topic T, or --tf-parent F "
                             "--tf-child F")
        if has_tf and not (self.tf_parent and self.tf_child):
            raise InputError("--tf-parent and --tf-child must be given together")
        if not (np.isfinite(self.max_gap_s) and self.max_gap_s > 0):
            raise InputError(f"--max-gap must be > 0 seconds, got {self.max_gap_s}")
        for name, v in (("--min-translation", self.min_translation_m),
                        ("--min-rotation", self.min_rotation_deg)):
            if not (np.isfinite(v) and v >= 0):
                raise InputError(f"{name} must be >= 0, got {v}")
        if self.max_frames is not None and int(self.max_frames) < 1:
            raise InputError(f"--max-frames must be >= 1, got {self.max_frames}")
        if self.intrinsics is not None:
            k = np.asarray(self.intrinsics, dtype=np.float64).reshape(-1)
            if k.size != 4 or not valid_intrinsics(make_K(*k)):
                raise InputError(f"--intrinsics must be fx,fy,cx,cy with fx, fy > 0, got "
                                 f"{list(self.intrinsics)}")
        extrinsic_matrix(self.camera_extrinsic)


def extrinsic_matrix(value) -> np.ndarray:
    """4x4 from None (identity), a 4x4 / 16 numbers, or 7 numbers x,y,z,qw,qx,qy,qz."""
    if value is None:
        return np.eye(4)
    v = np.asarray(value, dtype=np.float64)
    if v.size == 7:
        q = v.reshape(-1)[3:]
        if not np.all(np.isfinite(v)) or np.linalg.norm(q) < 1e-9:
            raise InputError(f"--camera-extrinsic: bad x,y,z,qw,qx,qy,qz {v.reshape(-1).tolist()}")
        return make_pose(quat_to_rotmat(q), v.reshape(-1)[:3])
    if v.size == 16 and is_rigid(v.reshape(4, 4), tol=1e-6):
        return v.reshape(4, 4).copy()
    raise InputError("--camera-extrinsic must be x,y,z,qw,qx,qy,qz or a rigid 4x4 matrix")


def is_bag(path) -> bool:
    """A ROS 1 .bag file, a rosbag2 .mcap/.db3 file, or a folder holding metadata.yaml."""
    p = Path(path)
    if p.is_dir():
        return (p / "metadata.yaml").is_file()
    return p.is_file() and p.suffix.lower() in BAG_SUFFIXES


def bag_format(path) -> str:
    p = Path(path)
    if p.suffix.lower() == ".bag":
        return "ROS 1"
    if p.suffix.lower() == ".mcap":
        return "rosbag2 (mcap)"
    if p.suffix.lower() == ".db3":
        return "rosbag2 (sqlite3)"
    kinds = {f.suffix for f in p.iterdir()} if p.is_dir() else set()
    return "rosbag2 (mcap)" if ".mcap" in kinds else "rosbag2 (sqlite3)" if ".db3" in kinds \
        else "rosbag2"


@contextmanager
def _guard(path: Path, what: str = "cannot read bag"):
    """Turn any failure of the bag library into one InputError line naming the bag."""
    try:
        yield
    except (InputError, MemoryError, KeyboardInterrupt):
        raise
    except Exception as e:  # rosbags, apsw, struct, zstd, lz4 ... all mean a bad bag here
        detail = " ".join(str(e).split())[:200] or type(e).__name__
        raise InputError(f"{path}: {what} ({type(e).__name__}: {detail}); "
                         "is it truncated or corrupt?") from e


def _open_reader(path: Path):
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    with _guard(path):
        reader = AnyReader([path], default_typestore=get_typestore(Stores.ROS2_JAZZY))
        reader.open()
    return reader


@dataclass(frozen=True)
class MsgRef:
    """Where one message lives: topic, connection id, log time and rank among equal times."""

    topic: str
    conn_id: int
    log_ns: int
    rank: int
    msgtype: str


class BagMessageStore:
    """Re-reads single messages from a bag on demand (one open reader per process)."""

    def __init__(self, path, reader=None):
        self.path = Path(path)
        self._reader = reader
        self._pid = os.getpid() if reader is not None else None
        self._lock = threading.Lock()

    def _get_reader(self):
        if self._reader is None or self._pid != os.getpid():
            self._reader = _open_reader(self.path)  # after fork: never reuse the parent's
            self._pid = os.getpid()
        return self._reader

    def message(self, ref: MsgRef):
        with self._lock:
            reader = self._get_reader()
            conns = [c for c in reader.connections if c.topic == ref.topic and c.id == ref.conn_id]
            with _guard(self.path, f"cannot re-read {ref.topic} at {ref.log_ns} ns"):
                seen = 0
                for _c, _t, raw in reader.messages(conns, start=ref.log_ns, stop=ref.log_ns + 1):
                    if seen == ref.rank:
                        return reader.deserialize(raw, ref.msgtype)
                    seen += 1
        raise InputError(f"{self.path}: message {ref.topic} at {ref.log_ns} ns is gone; "
                         "was the bag changed?")

    def close(self) -> None:
        with self._lock:
            if self._reader is not None and self._pid == os.getpid():
                try:
                    self._reader.close()
                except Exception:
                    pass
            self._reader = None

    def __getstate__(self):
        return {"path": self.path}

    def __setstate__(self, state):
        self.__init__(state["path"])


class _ImageLoader:
    def __init__(self, store: BagMessageStore, ref: MsgRef, where: str,
                 undistort: Optional[Undistorter]):
        self.store, self.ref, self.where, self.undistort = store, ref, where, undistort

    def __call__(self) -> np.ndarray:
        img = rm.decode_image(self.store.message(self.ref), self.ref.msgtype, self.where)
        return self.undistort(img) if self.undistort is not None else img


class _DepthLoader:
    def __init__(self, store: BagMessageStore, ref: MsgRef, where: str,
                 undistort: Optional[Undistorter], image_hw: Optional[tuple[int, int]]):
        self.store, self.ref, self.where = store, ref, where
        self.undistort, self.image_hw = undistort, image_hw

    def __call__(self) -> np.ndarray:
        d = rm.decode_depth(self.store.message(self.ref), self.ref.msgtype, self.where)
        if self.image_hw is not None and d.shape != tuple(self.image_hw):
            (h, w), (dh, dw) = self.image_hw, d.shape
            if abs(w / h - dw / dh) > 0.01:
                raise InputError(f"{self.where}: depth is {dw}x{dh} but the image is {w}x{h}; "
                                 "depth must be aligned to the image")
            d = cv2.resize(d, (w, h), interpolation=cv2.INTER_NEAREST)
        return self.undistort(d, nearest=True) if self.undistort is not None else d


def _topic_list(topics: dict) -> str:
    return ", ".join(f"{t} ({ty})" for t, ty in sorted(topics.items())) or "none"


def _require(path, topics: dict, topic: str, types: Sequence[str], flag: str) -> str:
    if topic not in topics:
        raise InputError(f"{path}: {flag} {topic} is not in the bag; topics: {_topic_list(topics)}")
    ty = topics[topic]
    if ty not in types:
        raise InputError(f"{path}: {flag} {topic} is {ty}, expected {' or '.join(types)}")
    return ty


def _camera_info_guess(image_topic: str) -> str:
    t = image_topic.rstrip("/")
    if t.endswith("/compressed") or t.endswith("/compressedDepth"):
        t = t.rsplit("/", 1)[0]
    return (t.rsplit("/", 1)[0] if "/" in t else "") + "/camera_info"


def _is_rect_topic(image_topic: str) -> bool:
    parts = [p for p in image_topic.split("/") if p and p not in ("compressed",)]
    return bool(parts) and "rect" in parts[-1]


def _calibration(info: dict, image_topic: str, info_topic: str):
    """(K, Undistorter or None) for images of `image_topic` described by CameraInfo `info`."""
    K, P, D = info["K"], info["P"], info["D"]
    if _is_rect_topic(image_topic) and valid_intrinsics(np.vstack([P[:2], [0, 0, 1]])) \
            and np.allclose(P[2], [0, 0, 1]):
        return P.copy(), None  # rectified image: its camera is P, with no distortion
    if not valid_intrinsics(K):
        raise InputError(f"{info_topic}: camera_info K is not a pinhole matrix "
                         f"({K.reshape(-1).tolist()}); is the camera calibrated? "
                         "(or give --intrinsics)")
    if D.size == 0 or np.all(np.abs(D) < 1e-12):
        return K.copy(), None
    model = info["model"].lower()
    if model in ("plumb_bob", "rational_polynomial", ""):
        return K.copy(), Undistorter(K, D, fisheye=False)
    if model in ("equidistant", "fisheye") and D.size >= 4:
        return K.copy(), Undistorter(K, D, fisheye=True)
    raise InputError(f"{info_topic}: unsupported distortion model '{info['model']}' "
                     "(give --intrinsics for an undistorted image topic)")


def _nearest(times: list[int], t: int) -> int:
    i = bisect.bisect_left(times, t)
    if i == 0:
        return 0
    if i >= len(times):
        return len(times) - 1
    return i if times[i] - t < t - times[i - 1] else i - 1


def _fmt_range(r) -> str:
    return "none" if r is None else f"[{r[0] / 1e9:.3f}, {r[1] / 1e9:.3f}] s"


class _Scan:
    """Everything one pass over the bag collects (stamps and references, no pixels)."""

    def __init__(self):
        self.images: list[tuple[int, MsgRef, Optional[tuple[int, int]], str]] = []
        self.depths: list[tuple[int, MsgRef]] = []
        self.infos: list[tuple[int, dict]] = []
        self.track = PoseTrack()
        self.tf = TFBuffer()
        self.pose_frames: set[str] = set()
        self.bad_poses = 0


def _scan(reader, path: Path, src: BagSource, types: dict, progress: bool) -> _Scan:
    from tqdm import tqdm

    wanted = {src.image_topic: "image"}
    if src.camera_info_topic:
        wanted[src.camera_info_topic] = "info"
    if src.depth_topic:
        wanted[src.depth_topic] = "depth"
    if src.pose_topic:
        wanted[src.pose_topic] = "pose"
    else:
        wanted.update({t: "tf" for t in TF_TOPICS if t in types})
    conns = [c for c in reader.connections if c.topic in wanted]
    total = sum(getattr(c, "msgcount", 0) or 0 for c in conns) or None
    s = _Scan()
    last: dict[int, tuple[int, int]] = {}  # conn id -> (log time, rank) of its last message
    checked: set[str] = set()
    bar = tqdm(total=total, desc=f"reading {path.name}", unit="msg", leave=False,
               disable=None if progress else True)  # None: only on a terminal
    it = reader.messages(conns)
    while True:
        with _guard(path):
            item = next(it, None)
        if item is None:
            break
        conn, log_ns, raw = item
        bar.update(1)
        kind, msgtype = wanted[conn.topic], conn.msgtype
        with _guard(path, f"cannot decode a {msgtype} message on {conn.topic}"):
            msg = reader.deserialize(raw, msgtype)
        prev_t, prev_rank = last.get(conn.id, (None, -1))
        rank = prev_rank + 1 if prev_t == log_ns else 0
        last[conn.id] = (log_ns, rank)
        if kind == "tf":
            static = TF_TOPICS[conn.topic]
            for tr in msg.transforms:
                xyz, q = rm.pose_of(tr, "geometry_msgs/msg/TransformStamped")
                if not s.tf.add(tr.header.frame_id, tr.child_frame_id, rm.stamp_ns(tr.header),
                                xyz, q, static=static):
                    s.bad_poses += 1
            continue
        t = rm.stamp_ns(msg.header) or log_ns
        ref = MsgRef(conn.topic, conn.id, log_ns, rank, msgtype)
        if kind == "image":
            where = f"{path.name}:{conn.topic}@{t / 1e9:.9f}"
            if conn.topic not in checked:
                rm.check_image_encoding(msg, msgtype, where)
                checked.add(conn.topic)
            hw = None if msgtype.endswith("CompressedImage") else (int(msg.height), int(msg.width))
            s.images.append((t, ref, hw, str(msg.header.frame_id)))
        elif kind == "depth":
            if conn.topic not in checked:
                rm.check_image_encoding(msg, msgtype, f"{path.name}:{conn.topic}@{t / 1e9:.9f}",
                                        depth=True)
                checked.add(conn.topic)
            s.depths.append((t, ref))
        elif kind == "info":
            s.infos.append((t, rm.camera_info(msg)))
        else:  # pose topic
            xyz, q = rm.pose_of(msg, msgtype)
            s.pose_frames.add(str(msg.header.frame_id))
            if not s.track.add(t, xyz, q):
                s.bad_poses += 1
    bar.close()
    s.images.sort(key=lambda x: x[0])
    s.depths.sort(key=lambda x: x[0])
    s.infos.sort(key=lambda x: x[0])
    return s


def _check_topics(path: Path, src: BagSource, types: dict) -> dict:
    """Validate topics and types; fills in a guessed camera info topic. Returns notes."""
    notes = {"image_type": _require(path, types, src.image_topic, rm.IMAGE_TYPES,
                                    "--image-topic")}
    if src.depth_topic:
        _require(path, types, src.depth_topic, rm.IMAGE_TYPES, "--depth-topic")
    if src.intrinsics is None:
        if src.camera_info_topic:
            _require(path, types, src.camera_info_topic, (rm.CAMERA_INFO_TYPE,),
                     "--camera-info-topic")
        else:
            guess = _camera_info_guess(src.image_topic)
            if types.get(guess) != rm.CAMERA_INFO_TYPE:
                infos = [t for t, ty in sorted(types.items()) if ty == rm.CAMERA_INFO_TYPE]
                raise InputError(f"{path}: no intrinsics for {src.image_topic}: {guess} is not in "
                                 f"the bag; give --camera-info-topic (CameraInfo topics: "
                                 f"{', '.join(infos) or 'none'}) or --intrinsics fx,fy,cx,cy")
            src.camera_info_topic = guess
    if src.pose_topic:
        notes["pose_type"] = _require(path, types, src.pose_topic, rm.POSE_TYPES, "--pose-topic")
    elif not any(types.get(t) == rm.TF_TYPE for t in TF_TOPICS):
        raise InputError(f"{path}: --tf-parent/--tf-child need /tf or /tf_static, which the bag "
                         f"lacks; topics: {_topic_list(types)}")
    return notes


def read_bag_frames(src: BagSource, progress: bool = True) -> tuple[list[Frame], dict]:
    """Frames (lazy images, camera-to-world poses, K, optional depth) and a summary dict."""
    from dataclasses import replace

    src = replace(src)  # the camera info guess is filled in on a copy
    src.validate()
    path = Path(src.path).expanduser()
    if not path.exists():
        raise InputError(f"{path}: no such bag")
    if not is_bag(path):
        raise InputError(f"{path}: not a bag (expected a .bag, .mcap or .db3 file, or a rosbag2 "
                         "folder with metadata.yaml)")
    E = extrinsic_matrix(src.camera_extrinsic)
    gap = int(round(src.max_gap_s * 1e9))
    reader = _open_reader(path)
    store = BagMessageStore(path, reader)
    try:
        with _guard(path):
            types = {name: info.msgtype for name, info in reader.topics.items()}
        notes = _check_topics(path, src, types)
        scan = _scan(reader, path, src, types, progress)
        frames, summary = _assemble(path, src, scan, store, E, gap)
    except BaseException:
        store.close()
        raise
    summary.update({"bag": str(path), "format": bag_format(path), **notes})
    return frames, summary


def _pose_lookup(path: Path, src: BagSource, scan: _Scan):
    """(callable t -> 4x4 or None, pose time range, description)."""
    if src.pose_topic:
        if len(scan.track) == 0:
            raise InputError(f"{path}: pose topic {src.pose_topic} has no valid messages")
        desc = f"topic {src.pose_topic} in frame {', '.join(sorted(scan.pose_frames))}"
        return (lambda t, gap: scan.track.at(t, gap)), scan.track.time_range(), desc
    try:
        scan.tf.chain(src.tf_parent, src.tf_child)
        rng = scan.tf.time_range(src.tf_parent, src.tf_child)
    except TFError as e:
        raise InputError(f"{path}: {e}") from None
    desc = f"tf {src.tf_parent} -> {src.tf_child}"
    return (lambda t, gap: scan.tf.lookup(src.tf_parent, src.tf_child, t, gap)), rng, desc


def _assemble(path: Path, src: BagSource, scan: _Scan, store: BagMessageStore, E: np.ndarray,
              gap: int) -> tuple[list[Frame], dict]:
    if not scan.images:
        raise InputError(f"{path}: image topic {src.image_topic} has no messages")
    lookup, pose_range, pose_desc = _pose_lookup(path, src, scan)
    img_range = (scan.images[0][0], scan.images[-1][0])

    posed = []  # (index in bag order, stamp, ref, hw, pose)
    for i, (t, ref, hw, _fid) in enumerate(scan.images):
        T = lookup(t, gap)
        if T is not None:
            posed.append((i, t, ref, hw, T @ E))
    if not posed:
        if pose_range is not None and (img_range[1] < pose_range[0] or img_range[0] > pose_range[1]):
            raise InputError(f"{path}: no overlap between image stamps {_fmt_range(img_range)} on "
                             f"{src.image_topic} and pose stamps {_fmt_range(pose_range)} ({pose_desc})")
        raise InputError(f"{path}: no image on {src.image_topic} has a pose within --max-gap "
                         f"{src.max_gap_s} s ({pose_desc}, stamps {_fmt_range(pose_range)})")

    keep = select_keyframes([p[4] for p in posed], src.min_translation_m, src.min_rotation_deg)
    after_kf = [posed[k] for k in keep]
    chosen = [after_kf[k] for k in spread(len(after_kf), src.max_frames)]

    # intrinsics
    if src.intrinsics is not None:
        fixed = (make_K(*[float(v) for v in src.intrinsics]), None)
        calib_for = lambda t: fixed  # noqa: E731
        K_desc = "--intrinsics"
    else:
        if not scan.infos:
            raise InputError(f"{path}: camera info topic {src.camera_info_topic} has no messages")
        info_times = [x[0] for x in scan.infos]
        cache: dict[int, tuple] = {}

        def calib_for(t):
            j = _nearest(info_times, t)
            if j not in cache:
                cache[j] = _calibration(scan.infos[j][1], src.image_topic, src.camera_info_topic)
            return cache[j]
        K_desc = f"camera info {src.camera_info_topic}"

    depth_times = [d[0] for d in scan.depths]
    frames: list[Frame] = []
    n_depth = n_undist = 0
    for i, t, ref, hw, T in chosen:
        K, und = calib_for(t)
        n_undist += und is not None
        where = f"{path.name}:{src.image_topic}@{t / 1e9:.9f}"
        load_depth = None
        if depth_times:
            j = _nearest(depth_times, t)
            if abs(depth_times[j] - t) <= gap:
                d_ref = scan.depths[j][1]
                load_depth = _DepthLoader(store, d_ref, f"{path.name}:{src.depth_topic}@"
                                          f"{depth_times[j] / 1e9:.9f}", und, hw)
                n_depth += 1
        frames.append(Frame(name=f"frame{i:06d}", K=np.array(K, dtype=np.float64), pose=T,
                            load_image=_ImageLoader(store, ref, where, und),
                            load_depth=load_depth, source=where, stamp=t / 1e9))
    _check_sizes(path, src, scan, chosen)

    summary = {
        "image_topic": src.image_topic,
        "pose_source": pose_desc,
        "intrinsics": K_desc,
        "images": len(scan.images),
        "no_pose": len(scan.images) - len(posed),
        "dropped_keyframe": len(posed) - len(after_kf),
        "dropped_cap": len(after_kf) - len(chosen),
        "used": len(frames),
        "image_stamps": _fmt_range(img_range),
        "pose_stamps": _fmt_range(pose_range),
        "invalid_pose_samples": scan.bad_poses,
        "undistorted": n_undist,
    }
    if src.depth_topic:
        summary.update({"depth_topic": src.depth_topic, "with_depth": n_depth,
                        "no_depth": len(frames) - n_depth})
    warn = _frame_warning(src, scan)
    if warn:
        summary["warning"] = warn
    return frames, summary


def _check_sizes(path: Path, src: BagSource, scan: _Scan, chosen) -> None:
    """Raw images must have the size the camera info describes."""
    if src.intrinsics is not None or not scan.infos:
        return
    info_times = [x[0] for x in scan.infos]
    for _i, t, _ref, hw, _T in chosen:
        info = scan.infos[_nearest(info_times, t)][1]
        if hw is not None and info["width"] > 0 and info["height"] > 0 \
                and (info["height"], info["width"]) != hw:
            raise InputError(f"{path}: {src.image_topic} images are {hw[1]}x{hw[0]} but "
                             f"{src.camera_info_topic} describes {info['width']}x{info['height']}")


def _frame_warning(src: BagSource, scan: _Scan) -> Optional[str]:
    """Hint when the pose seems to be of a body frame rather than the camera optical frame."""
    if src.camera_extrinsic is not None or not scan.images:
        return None
    cam = scan.images[0][3].lstrip("/")
    if src.tf_child and cam and cam != src.tf_child.lstrip("/") and cam in scan.tf.frames():
        return (f"images are in frame '{cam}' but --tf-child is '{src.tf_child}'; if that is not "
                f"the camera optical frame, use --tf-child {cam}")
    return None


def format_summary(summary: dict) -> str:
    """Human-readable lines for the CLI."""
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
