"""acesel-align: the node's `map_alignment` (and `map_alignment_scale`) from poses known in both
frames.

    acesel-align ACESEL.csv MAP.csv [--no-scale] [--output params.yaml]
    acesel-align BOTH.csv [--no-scale] [--output params.yaml]

Two files: POSES.csv-style tables (docs/reference.md, "POSES.csv"; only `name`, `tx`, `ty`,
`tz` are required, plus `qw, qx, qy, qz` for the orientation check and `ok`), one with camera
positions in the acesel map frame (e.g. `acesel-localize` on images, or the map's own training
poses), one with the same images' positions in the robot's map frame; rows are matched by `name`.
One file: columns `acesel_tx, acesel_ty, acesel_tz, map_tx, map_ty, map_tz` (and optionally
`acesel_qw ...`, `map_qw ...`), one row per image.

Fits X_map = s R X_acesel + t (Umeyama; `--no-scale`: s = 1, for a metric map) to the camera
positions, prints the residuals (and, with quaternions in both, how far the aligned orientations
disagree: large values mean the two tables are not poses of the same frame), and the parameters
to give the node. Exit status 2 on bad input (one line).
"""
from __future__ import annotations

import argparse
import csv
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import numpy as np

from ..core.alignment import AlignmentFit, rotation_residuals_deg, umeyama
from ..core.errors import InputError
from ..core.geometry import quat_to_rotmat
from ..core.atomic import write_text_atomic
from .common import run_main

PROG = "acesel-align"
T_COLS = ("tx", "ty", "tz")
Q_COLS = ("qw", "qx", "qy", "qz")


@dataclass(frozen=True)
class Correspondences:
    names: list[str]
    src: np.ndarray                 # N x 3, acesel map frame
    dst: np.ndarray                 # N x 3, map_frame
    src_R: Optional[np.ndarray]     # N x 3 x 3, when both tables have quaternions
    dst_R: Optional[np.ndarray]


def _read_rows(path: Path) -> tuple[list[str], list[tuple[int, dict]]]:
    try:
        with open(path, newline="") as f:
            reader = csv.DictReader(f)
            rows = [(i + 2, row) for i, row in enumerate(reader)]
            return [c.strip() for c in (reader.fieldnames or [])], rows
    except OSError as exc:
        raise InputError(f"{path}: cannot read: {exc.strerror or exc}") from None
    except (csv.Error, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: not a CSV file: {exc}") from None


def _require(path: Path, header: list[str], cols) -> None:
    missing = [c for c in cols if c not in header]
    if missing:
        raise InputError(f"{path}: missing column(s) {', '.join(missing)} "
                         f"(has: {', '.join(header) or 'none'})")


def _numbers(path: Path, line: int, row: dict, cols) -> Optional[np.ndarray]:
    """The columns as floats; None if all are empty (a frame that was not localized)."""
    texts = [(row.get(c) or "").strip() for c in cols]
    if not any(texts):
        return None
    try:
        v = np.array([float(t) for t in texts])
    except ValueError:
        raise InputError(f"{path}:{line}: columns {', '.join(cols)} must be numbers, got "
                         f"{texts}") from None
    if not np.all(np.isfinite(v)):
        raise InputError(f"{path}:{line}: columns {', '.join(cols)} must be finite, got {texts}")
    return v


def _rot(path: Path, line: int, q: Optional[np.ndarray]) -> Optional[np.ndarray]:
    if q is None:
        return None
    if np.linalg.norm(q) < 1e-9:
        raise InputError(f"{path}:{line}: zero quaternion")
    return quat_to_rotmat(q)


def _usable(row: dict) -> bool:
    return (row.get("ok") or "1").strip() not in ("0", "false", "False")


def _poses(path: Path) -> tuple[dict[str, tuple[np.ndarray, Optional[np.ndarray]]], bool]:
    header, rows = _read_rows(path)
    _require(path, header, ("name",) + T_COLS)
    has_q = all(c in header for c in Q_COLS)
    out = {}
    for line, row in rows:
        name = (row.get("name") or "").strip()
        if not name or not _usable(row):
            continue
        t = _numbers(path, line, row, T_COLS)
        if t is None:
            continue
        if name in out:
            raise InputError(f"{path}:{line}: name {name!r} appears twice")
        out[name] = (t, _rot(path, line, _numbers(path, line, row, Q_COLS)) if has_q else None)
    return out, has_q


def read_two(src_path: Path, dst_path: Path) -> Correspondences:
    src, src_q = _poses(src_path)
    dst, dst_q = _poses(dst_path)
    names = sorted(set(src) & set(dst))
    with_rot = src_q and dst_q and all(src[n][1] is not None and dst[n][1] is not None
                                       for n in names)
    return Correspondences(
        names, np.array([src[n][0] for n in names]).reshape(-1, 3),
        np.array([dst[n][0] for n in names]).reshape(-1, 3),
        np.array([src[n][1] for n in names]) if with_rot and names else None,
        np.array([dst[n][1] for n in names]) if with_rot and names else None)


def read_one(path: Path) -> Correspondences:
    header, rows = _read_rows(path)
    a_t = tuple("acesel_" + c for c in T_COLS)
    m_t = tuple("map_" + c for c in T_COLS)
    _require(path, header, a_t + m_t)
    a_q, m_q = tuple("acesel_" + c for c in Q_COLS), tuple("map_" + c for c in Q_COLS)
    has_q = all(c in header for c in a_q + m_q)
    names, src, dst, src_R, dst_R = [], [], [], [], []
    for line, row in rows:
        if not _usable(row):
            continue
        a, m = _numbers(path, line, row, a_t), _numbers(path, line, row, m_t)
        if a is None or m is None:
            continue
        names.append((row.get("name") or f"line {line}").strip())
        src.append(a)
        dst.append(m)
        if has_q:
            src_R.append(_rot(path, line, _numbers(path, line, row, a_q)))
            dst_R.append(_rot(path, line, _numbers(path, line, row, m_q)))
    with_rot = has_q and names and all(r is not None for r in src_R + dst_R)
    return Correspondences(names, np.array(src).reshape(-1, 3), np.array(dst).reshape(-1, 3),
                           np.array(src_R) if with_rot else None,
                           np.array(dst_R) if with_rot else None)


def params_yaml(fit: AlignmentFit) -> str:
    """The two parameters as a params file for the node (key `localizer`)."""
    p = ", ".join(f"{v:.9g}" for v in fit.similarity.params())
    return ("localizer:\n  ros__parameters:\n"
            f"    map_alignment: [{p}]\n"
            f"    map_alignment_scale: {fit.similarity.scale:.9g}\n")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=PROG, description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog="\n\n".join(__doc__.split("\n\n")[1:]))
    p.add_argument("csv", nargs="+", metavar="CSV",
                   help="ACESEL.csv MAP.csv (matched by name), or one CSV with both")
    p.add_argument("--no-scale", action="store_true",
                   help="rigid alignment (scale 1), for a map made from metric poses")
    p.add_argument("--output", default=None, metavar="PARAMS.yaml",
                   help="also write the parameters as a params file")
    return p


def _main(argv) -> int:
    args = build_parser().parse_args(argv)
    paths = [Path(c) for c in args.csv]
    if len(paths) > 2:
        raise InputError(f"expected one or two CSV files, got {len(paths)}")
    corr = read_two(*paths) if len(paths) == 2 else read_one(paths[0])
    if len(corr.names) < 3:
        raise InputError(f"only {len(corr.names)} image(s) have a position in both frames; "
                         "the alignment needs at least 3 (not all on one line)")
    fit = umeyama(corr.src, corr.dst, with_scale=not args.no_scale)
    s = fit.similarity
    kind = "rigid (scale fixed at 1)" if args.no_scale else "similarity"
    angle = math.degrees(math.acos(min(1.0, max(-1.0, (np.trace(s.rotation) - 1) / 2))))
    print(f"{len(corr.names)} positions; {kind}: scale {s.scale:.9g}, rotation {angle:.3f} deg, "
          f"translation [{', '.join(f'{v:.4f}' for v in s.translation)}]")
    worst = int(np.argmax(fit.residuals))
    print(f"position residuals (map_frame units): rms {fit.rms:.4f}, median "
          f"{float(np.median(fit.residuals)):.4f}, max {fit.residuals[worst]:.4f} "
          f"({corr.names[worst]})")
    if corr.src_R is not None:
        rot = rotation_residuals_deg(s, corr.src_R, corr.dst_R)
        print(f"orientation check (deg): median {float(np.median(rot)):.3f}, max "
              f"{float(rot.max()):.3f}")
    text = params_yaml(fit)
    print(text, end="")
    if args.output:
        write_text_atomic(args.output, text)
        print(f"-> {args.output}")
    return 0


def main(argv=None) -> int:
    return run_main(PROG, _main, argv)
