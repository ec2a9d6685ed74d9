"""Generated family scenes on disk: each made once under a root folder and reused.

A scene's folder name holds its family, seed, frame counts and height; it is reused when its
scene.json says the same, and otherwise generated anew into a temporary folder that replaces
it only once complete, so an interrupted generation never leaves a half scene behind.
"""
from __future__ import annotations

import json
import time
from pathlib import Path

from acesel_ros.core.atomic import atomic_dir

from .families import FAMILIES, generate_family


def scene_dir(root: Path, family: str, seed: int, n_train, n_test, height: int) -> tuple[Path, int, int]:
    """Where the generated scene of a family lives, with its frame counts (defaults filled in)."""
    fam = FAMILIES[family]
    n_train = fam.n_train if n_train is None else n_train
    n_test = fam.n_test if n_test is None else n_test
    return root / f"{family}_s{seed}_{n_train}x{n_test}_h{height}", n_train, n_test


def ensure_scene(root: Path, family: str, seed: int, n_train, n_test, height: int) -> Path:
    """The generated scene folder for a family (reused when its scene.json matches)."""
    path, n_train, n_test = scene_dir(root, family, seed, n_train, n_test, height)
    meta = path / "scene.json"
    if meta.is_file():
        m = json.loads(meta.read_text())
        if (m.get("family"), m.get("seed"), m.get("n_train"), m.get("n_test"), m.get("height")) == \
                (family, seed, n_train, n_test, height):
            return path
    t0 = time.time()
    print(f"generating scene {family} (seed {seed}, {n_train}+{n_test} frames, {height} px) ...", flush=True)
    with atomic_dir(path, replace=True) as tmp:
        generate_family(family, tmp, seed=seed, n_train=n_train, n_test=n_test, height=height)
    print(f"  {path} ({time.time() - t0:.0f} s)", flush=True)
    return path
