"""read_bag_frames: check the request, open the bag, plan the topics, scan once, assemble."""
from __future__ import annotations

from pathlib import Path

from ...core.errors import InputError
from ...core.frames import Frame
from .assemble import assemble
from .options import BagSource
from .scan import scan_bag
from .source import bag_format, guard, is_bag, open_reader
from .store import BagMessageStore
from .topics import plan_topics


def read_bag_frames(src: BagSource, progress: bool = True) -> tuple[list[Frame], dict]:
    """Frames (lazy images, camera-to-world poses, K, optional depth) and a summary dict."""
    src.validate()
    path = Path(src.path).expanduser()
    if not path.exists():
        raise InputError(f"{path}: no such bag")
    if not is_bag(path):
        raise InputError(f"{path}: not a bag (expected a .bag, .mcap or .db3 file, or a rosbag2 "
                         "folder with metadata.yaml)")
    reader = open_reader(path)
    store = BagMessageStore(path, reader)
    try:
        with guard(path):
            types = {name: info.msgtype for name, info in reader.topics.items()}
        plan = plan_topics(path, src, types)
        scan = scan_bag(reader, path, plan, progress)
        frames, summary = assemble(path, src, plan, scan, store)
    except BaseException:
        store.close()
        raise
    summary.update({"bag": str(path), "format": bag_format(path), "image_type": plan.image_type})
    if plan.pose_type:
        summary["pose_type"] = plan.pose_type
    return frames, summary
