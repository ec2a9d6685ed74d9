"""Test-wide settings and the fixtures that are costly to build, made once per test run.

ROS 2 discovery stays on this host (no DDS traffic off loopback), whether the suite runs through
.ci/run or pytest directly.

A shared fixture is built once per run even when pytest-xdist runs the suite in several worker
processes: the first worker to need it builds it under a file lock in the run's common
temporary folder, and the others find it there."""
from __future__ import annotations

import os

import pytest

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")


def _run_folder(tmp_path_factory, name: str):
    """A folder shared by every worker of this run (the plain base folder without xdist)."""
    base = tmp_path_factory.getbasetemp()
    if os.environ.get("PYTEST_XDIST_WORKER"):
        base = base.parent
    return base / name


@pytest.fixture(scope="session")
def mapped_scene(tmp_path_factory):
    """The end-to-end tests' scene and its map (test/mapped_scene.py), built once per run."""
    from filelock import FileLock

    from mapped_scene import load_mapped_scene, map_scene

    root = _run_folder(tmp_path_factory, "mapped_scene")
    with FileLock(str(root) + ".lock"):
        found = load_mapped_scene(root)
        return found if found is not None else map_scene(root)
