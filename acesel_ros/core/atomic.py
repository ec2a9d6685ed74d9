"""Atomic outputs: the one place that writes files so that a reader never sees half of one.

Every output goes to a temporary name in the destination's own directory (same filesystem),
is flushed to disk and then renamed over the destination with `os.replace`. On any failure,
interrupts included, the temporary is removed and the destination is left as it was.
"""
from __future__ import annotations

import contextlib
import os
import secrets
import shutil
from pathlib import Path

from .errors import InputError


def _temp_name(path: Path, suffix: str = ".tmp") -> Path:
    return path.parent / f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}{suffix}"


def _fsync(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _fsync_dir(path: Path) -> None:
    """Make a rename durable; not every filesystem allows a directory fsync."""
    with contextlib.suppress(OSError):
        _fsync(path)


@contextlib.contextmanager
def atomic_path(path, suffix: str | None = None):
    """Yield a temporary file path beside `path`; on a clean exit it replaces `path`.

    For writers that want a file name (matplotlib's savefig, np.save, cv2.imwrite). `suffix`
    is the temporary's extension, for writers that choose the format from it (default: the
    destination's own). The destination's directory is created if missing."""
    path = Path(path)
    if path.is_dir():
        raise InputError(f"{path}: is a directory, not a file name")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _temp_name(path, suffix if suffix is not None else (path.suffix or ".tmp"))
    try:
        yield tmp
        if not tmp.exists():
            raise OSError(f"{path}: the writer produced no file")
        _fsync(tmp)
        os.replace(tmp, path)
        _fsync_dir(path.parent)
    finally:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()


def write_bytes_atomic(path, data: bytes) -> None:
    """Write `data` to `path` atomically (temporary file, fsync, rename)."""
    with atomic_path(path) as tmp:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)  # umask applies
        with os.fdopen(fd, "wb") as f:
            f.write(data)


def write_text_atomic(path, text: str) -> None:
    """Write `text` (UTF-8) to `path` atomically."""
    write_bytes_atomic(path, text.encode("utf-8"))


@contextlib.contextmanager
def atomic_dir(path, replace: bool = False):
    """Yield a temporary directory beside `path`; on a clean exit it becomes `path`.

    With `replace`, an existing `path` is swapped out and removed only once the new one is in
    place (and put back if the swap fails); without it an existing `path` is refused. On any
    failure the temporary directory is removed and `path` is as it was."""
    path = Path(path)
    if path.exists() and not replace:
        raise InputError(f"{path}: already exists")
    if path.exists() and not path.is_dir():
        raise InputError(f"{path}: exists and is not a directory")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _temp_name(path, "")
    tmp.mkdir()
    old = None
    try:
        yield tmp
        if path.exists():
            old = _temp_name(path, ".old")
            os.replace(path, old)
        try:
            os.replace(tmp, path)
        except BaseException:
            if old is not None:
                os.replace(old, path)  # put the previous folder back
                old = None
            raise
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
