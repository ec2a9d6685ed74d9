"""COLMAP's text model: cameras.txt and images.txt -> cameras and images (colmap_model.py).

cameras.txt: `CAMERA_ID MODEL WIDTH HEIGHT PARAMS...` per line. images.txt: two lines per image,
`IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME` (world-to-camera) and its POINTS2D line (not
read). `#` lines are comments. Errors name FILE:LINE.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..core.errors import InputError
from .colmap_model import (ColmapCamera, ColmapImage, camera_to_world, make_camera,
                           supported_model)


def _data_lines(path: Path):
    """(line number, text) of the non-comment lines; blank lines are kept (images.txt needs them)."""
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except OSError as e:
        raise InputError(f"{path}: cannot read ({e.strerror or e})") from None
    for i, line in enumerate(text.splitlines(), start=1):
        if not line.lstrip().startswith("#"):
            yield i, line.strip()


def _floats(toks, where: str) -> list[float]:
    try:
        vals = [float(t) for t in toks]
    except ValueError:
        raise InputError(f"{where}: bad number in '{' '.join(toks)[:60]}'") from None
    if not all(np.isfinite(vals)):
        raise InputError(f"{where}: non-finite number")
    return vals


def _int(tok: str, where: str, what: str) -> int:
    try:
        return int(tok)
    except ValueError:
        raise InputError(f"{where}: {what} '{tok}' is not an integer") from None


def read_cameras_text(path: Path) -> dict[int, ColmapCamera]:
    cams: dict[int, ColmapCamera] = {}
    for ln, line in _data_lines(path):
        if not line:
            continue
        where = f"{path}:{ln}"
        toks = line.split()
        if len(toks) < 4:
            raise InputError(f"{where}: expected CAMERA_ID MODEL WIDTH HEIGHT PARAMS...")
        cid = _int(toks[0], where, "camera id")
        model = supported_model(toks[1], where)
        w, h = _int(toks[2], where, "width"), _int(toks[3], where, "height")
        cam = make_camera(model, w, h, _floats(toks[4:], where), where)
        if cid in cams:
            raise InputError(f"{where}: camera id {cid} defined twice")
        cams[cid] = cam
    if not cams:
        raise InputError(f"{path}: no cameras defined")
    return cams


def read_images_text(path: Path, cams: dict[int, ColmapCamera]) -> list[ColmapImage]:
    lines = list(_data_lines(path))
    out: list[ColmapImage] = []
    i = 0
    while i < len(lines):
        ln, line = lines[i]
        if not line:  # stray blank line where an image line would be
            i += 1
            continue
        where = f"{path}:{ln}"
        toks = line.split()
        if len(toks) < 10:
            raise InputError(f"{where}: expected IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME")
        _int(toks[0], where, "image id")
        q_t = _floats(toks[1:8], where)
        cid = _int(toks[8], where, "camera id")
        if cid not in cams:
            raise InputError(f"{where}: image refers to camera {cid}, which cameras.txt does not "
                             f"define")
        name = line.split(None, 9)[9]  # the rest of the line (names may hold spaces)
        out.append(ColmapImage(name, cid, camera_to_world(q_t[:4], q_t[4:7], where), where))
        i += 2  # skip the POINTS2D line that follows every image line (it may be empty)
    if not out:
        raise InputError(f"{path}: no images listed")
    return out
