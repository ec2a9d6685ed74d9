"""Test-wide settings and the fixtures that are costly to build, made once per test run.

ROS 2 discovery stays on this host (no DDS traffic off loopback), whether the suite runs through
.ci/run or pytest directly.

A shared fixture is built once per run even when pytest-xdist runs the suite in several worker
processes: the first worker to need it builds it under a file lock in the run's common
temporary folder, and the others find it there."""
from __future__ import annotations

import os
import sys

import pytest

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")

# Under pytest-xdist each worker gets its share of the cores for its thread pools (and passes it
# on to the commands and nodes it starts): OpenMP threads spin while they wait, and two workers
# with a pool of every core each made small torch operations up to 6x slower than one thread.
_WORKERS = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))
if _WORKERS > 1:
    _THREADS = str(max(1, (os.cpu_count() or 1) // _WORKERS))
    for _var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        os.environ.setdefault(_var, _THREADS)
    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(int(os.environ["OMP_NUM_THREADS"]))


# Modules whose module-scoped fixtures are costly (a trained map, colcon and wheel builds, scene
# families) run whole on one worker, so that each fixture is built once (--dist loadgroup).
WHOLE_MODULES = {"test_scene_memory", "test_mapfile_validation", "test_packaging", "test_scenes"}


@pytest.hookimpl(tryfirst=True)
def pytest_collection_modifyitems(config, items):
    for item in items:
        name = item.module.__name__ if item.module is not None else ""
        if name in WHOLE_MODULES:
            item.add_marker(pytest.mark.xdist_group(name))


def _run_folder(tmp_path_factory, name: str):
    """A folder shared by every worker of this run (the plain base folder without xdist)."""
    base = tmp_path_factory.getbasetemp()
    if os.environ.get("PYTEST_XDIST_WORKER"):
        base = base.parent
    return base / name


def _built_once(tmp_path_factory, name: str, load, build):
    """`load(root)` of the run's shared folder `name`, or `build(root)` where it finds nothing:
    under a file lock, so that of all xdist workers only the first builds it."""
    from filelock import FileLock

    root = _run_folder(tmp_path_factory, name)
    with FileLock(str(root) + ".lock"):
        found = load(root)
        return found if found is not None else build(root)


@pytest.fixture(scope="session")
def mapped_scene(tmp_path_factory):
    """The end-to-end tests' scene and its map (test/mapped_scene.py), built once per run."""
    from mapped_scene import load_mapped_scene, map_scene

    return _built_once(tmp_path_factory, "mapped_scene", load_mapped_scene, map_scene)


@pytest.fixture(scope="session")
def tiny_site(tmp_path_factory):
    """The site tests' three-room site and its scene (test/tiny_site.py), built once per run."""
    from tiny_site import build_site, load_site

    return _built_once(tmp_path_factory, "tiny_site", load_site, build_site)
