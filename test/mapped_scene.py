"""The one small synthetic scene that the end-to-end tests map through `acesel-map`, and the
command runner they share. conftest.py builds it once per test run (fixture `mapped_scene`):
the commands' tests and the node's test localize against the same map."""
from __future__ import annotations

import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

STDOUT = "acesel-map.stdout"

@dataclass(frozen=True)
class MappedScene:
    root: Path  # a scratch folder of the run that holds the scene, the map and its plots
    scene: Path  # ACE layout: scene/train, scene/test
    map_path: Path
    map_stdout: str  # what `acesel-map` printed


def run_cli(name: str, *args, timeout: float = 900) -> subprocess.CompletedProcess:
    """`python -m acesel_ros.cli.NAME ARGS...` in a subprocess, as a user runs the command."""
    return subprocess.run([sys.executable, "-m", f"acesel_ros.cli.{name}", *map(str, args)],
                          capture_output=True, text=True, timeout=timeout)


def map_scene(root: Path) -> MappedScene:
    """A generated room (60 mapping frames with depth, 12 queries, 320x240) mapped into `root`
    by `acesel-map` with the tests' tiny schedule."""
    from acesel_lab.scenes.synthetic import generate_scene
    from tiny_config import TINY_FLAGS

    root.mkdir(parents=True, exist_ok=True)
    scene = generate_scene(root / "scene", seed=11, n_train=60, n_test=12, height=240)
    map_path = root / "scene.acesel"
    r = run_cli("map", scene, "--output", map_path, *TINY_FLAGS, "--quiet")
    assert r.returncode == 0, r.stderr
    (root / STDOUT).write_text(r.stdout)  # last: its presence marks a finished map
    return MappedScene(root, scene, map_path, r.stdout)


def load_mapped_scene(root: Path) -> MappedScene | None:
    """The scene that `map_scene` finished in `root` before (another test process), or None."""
    if not (root / STDOUT).is_file():
        return None
    return MappedScene(root, root / "scene", root / "scene.acesel", (root / STDOUT).read_text())
