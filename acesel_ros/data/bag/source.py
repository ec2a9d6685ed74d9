"""Recognising and opening a bag (rosbag2 sqlite3 or mcap, ROS 1) with `rosbags`, and turning
any failure of the bag library into one InputError line naming the bag."""
from __future__ import annotations

from contextlib import contextmanager
from pathlib import Path

from ...core.errors import InputError

BAG_SUFFIXES = (".bag", ".mcap", ".db3")


def is_bag(path) -> bool:
    """A ROS 1 .bag file, a rosbag2 .mcap/.db3 file, or a folder holding metadata.yaml."""
    p = Path(path)
    if p.is_dir():
        return (p / "metadata.yaml").is_file()
    return p.is_file() and p.suffix.lower() in BAG_SUFFIXES


def bag_format(path) -> str:
    """"ROS 1", "rosbag2 (mcap)", "rosbag2 (sqlite3)" or "rosbag2"."""
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix == ".bag":
        return "ROS 1"
    if suffix == ".mcap":
        return "rosbag2 (mcap)"
    if suffix == ".db3":
        return "rosbag2 (sqlite3)"
    kinds = {f.suffix for f in p.iterdir()} if p.is_dir() else set()
    if ".mcap" in kinds:
        return "rosbag2 (mcap)"
    return "rosbag2 (sqlite3)" if ".db3" in kinds else "rosbag2"


@contextmanager
def guard(path: Path, what: str = "cannot read bag"):
    """Turn any failure of the bag library into one InputError line naming the bag."""
    try:
        yield
    except (InputError, MemoryError, KeyboardInterrupt):
        raise
    except Exception as e:  # rosbags, apsw, struct, zstd, lz4 ... all mean a bad bag here
        detail = " ".join(str(e).split())[:200] or type(e).__name__
        raise InputError(f"{path}: {what} ({type(e).__name__}: {detail}); "
                         "is it truncated or corrupt?") from e


def open_reader(path: Path):
    """An opened rosbags AnyReader (ROS 2 Jazzy types for messages without definitions)."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    with guard(path):
        reader = AnyReader([path], default_typestore=get_typestore(Stores.ROS2_JAZZY))
        reader.open()
    return reader
