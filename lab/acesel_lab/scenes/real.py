"""Real captures as benchmark scenes: a capture folder (e.g. `../shared/real/fox`) is read
through the product's reader registry, split into train/test by holding out every Nth frame
(as `acesel-export --holdout-every N`) and written once as an ACE SCENE under the benchmark's
scenes folder, so that the real captures run through the same benchmark code as the
generated families.

Units are the capture's own (SfM captures are not metric): their rows are read by median
rotation error and by translation error as a share of the camera spread, not by the
metre thresholds.
"""
from __future__ import annotations

import json
import os
import re
from dataclasses import dataclass
from pathlib import Path

from acesel_ros.core.atomic import atomic_dir, write_text_atomic
from acesel_ros.core.errors import InputError
from acesel_ros.data.ace_layout import write_ace_folder
from acesel_ros.data.holdout import held_out_index, holdout_split
from acesel_ros.data.reader_protocol import ReadOptions
from acesel_ros.data.registry import read_frames

# beside the repository (lab/acesel_lab/scenes/real.py -> REPO/../shared/real)
DEFAULT_ROOT = Path(__file__).resolve().parents[3].parent / "shared" / "real"
ROOT_ENV = "ACESEL_REAL_DATA"


@dataclass(frozen=True)
class RealCapture:
    folder: str  # under the real-captures root
    holdout_every: int
    description: str
    headline: str = "pct_1spread_1deg"  # the accuracy column the bench summary ranks by


REAL_CAPTURES: dict[str, RealCapture] = {
    "fox": RealCapture("fox", 4, "50 hand-held phone photos of a figurine on a table (transforms.json, "
                                 "distorted, SfM units); every 4th held out"),
    "fern": RealCapture("fern", 5, "20 forward-facing LLFF photos of a fern (poses_bounds.npy, images_8, "
                                   "SfM units); every 5th held out"),
}


def real_root(given: str | None = None) -> Path:
    """The real-captures folder: `given`, else $ACESEL_REAL_DATA, else ../shared/real beside
    the repository (it may not exist: see `missing_reason`)."""
    if given:
        return Path(given)
    env = os.environ.get(ROOT_ENV)
    return Path(env) if env else DEFAULT_ROOT


def missing_reason(name: str, root: Path) -> str | None:
    """Why the real capture `name` cannot run (None when its folder is there)."""
    folder = root / REAL_CAPTURES[name].folder
    if not folder.is_dir():
        return f"{name}: skipped, {folder} not found (real captures: --real-root or ${ROOT_ENV})"
    return None


@dataclass(frozen=True)
class Fold:
    """One cross-validation fold's scene: the capture, every Nth frame held out, from `offset`."""
    capture: str
    every: int
    offset: int


_FOLD = re.compile(r"^(?P<capture>.+)_every(?P<every>\d+)_at(?P<offset>\d+)$")


def fold_of(scene_name: str) -> Fold | None:
    """The fold a scene folder's name says (as real_scene_dir names it), None for any other."""
    m = _FOLD.match(scene_name)
    return Fold(m["capture"], int(m["every"]), int(m["offset"])) if m else None


def real_scene_dir(out_root: Path, name: str, offset: int | None = None) -> Path:
    every = REAL_CAPTURES[name].holdout_every
    return out_root / (f"{name}_every{every}" if offset is None else f"{name}_every{every}_at{offset}")


def ensure_real_scene(out_root: Path, name: str, root: Path, offset: int | None = None) -> Path:
    """The ACE SCENE (train/, test/) of the real capture `name`, exported once and reused while
    its scene.json names the same source folder and split. `offset`: which index mod
    `holdout_every` is held out (default the product's, every // 2); the offsets 0..N-1 are the
    folds of a cross-validation, for captures whose one split holds too few queries to judge."""
    cap = REAL_CAPTURES[name]
    source = (root / cap.folder).resolve()
    path = real_scene_dir(out_root, name, offset)
    meta = {"real_capture": name, "source": str(source), "holdout_every": cap.holdout_every,
            "holdout_offset": held_out_index(cap.holdout_every, offset)}
    info = path / "scene.json"
    if info.is_file():
        saved = json.loads(info.read_text())
        if {k: saved.get(k) for k in meta} == meta:
            return path
    if not source.is_dir():
        raise InputError(f"{source}: real capture {name!r} not found")
    frames = read_frames(source, ReadOptions(split="train"))
    train, test = holdout_split(frames, cap.holdout_every, offset)
    with atomic_dir(path, replace=True) as tmp:
        write_ace_folder(train, tmp / "train")
        write_ace_folder(test, tmp / "test")
        write_text_atomic(tmp / "scene.json", json.dumps(
            {**meta, "n_train": len(train), "n_test": len(test),
             "description": cap.description}, indent=1) + "\n")
    return path


def _main(argv=None) -> int:
    import argparse

    p = argparse.ArgumentParser(description="Export a real capture's cross-validation folds as ACE "
                                            "SCENEs (one per held-out offset) and print their folders.")
    p.add_argument("name", choices=sorted(REAL_CAPTURES))
    p.add_argument("--out", required=True, help="where the SCENE folders go")
    p.add_argument("--real-root", default=None, help=f"the captures (default ${ROOT_ENV} or ../shared/real)")
    args = p.parse_args(argv)
    root = real_root(args.real_root)
    reason = missing_reason(args.name, root)
    if reason:
        raise SystemExit(reason)
    for k in range(REAL_CAPTURES[args.name].holdout_every):
        print(ensure_real_scene(Path(args.out), args.name, root, offset=k))
    return 0


if __name__ == "__main__":
    raise SystemExit(_main())
