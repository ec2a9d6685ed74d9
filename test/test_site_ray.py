"""Sites mapped on real Ray clusters: a local one (`ray.init(num_cpus=2)`), whose first attempt
at one cell is killed partway (the tests' own task wrapper, cell_kill.py), and a head and a
worker node started as processes of their own, reached through `acesel-map --site
--ray-address`, each node running one of the cells (Ray's own task events say where each task
ran). The module runs on one xdist worker."""
from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest
import ray

from acesel_ros.core.config import partition_config
from acesel_ros.core.geometry import pose_error
from acesel_ros.core.localizer import Localizer
from acesel_ros.core.mapcheck import check_map
from acesel_ros.data.registry import read_frames
from acesel_ros.site import runners
from acesel_ros.site.cell_task import InputSpec
from acesel_ros.site.manifest import check_site
from acesel_ros.site.mapping import map_site
from cell_kill import KILL_ENV
from cell_kill import run_cell as killing_run_cell
from mapped_scene import run_cli
from site_scene import CELL_SIZE, FLAGS, OVERLAP, SCHEDULE, corridor_scene

pytestmark = pytest.mark.xdist_group("site_ray")

RAY = Path(sys.executable).with_name("ray")  # the ray command of this environment
ENV = dict(os.environ, RAY_USAGE_STATS_ENABLED="0", OMP_NUM_THREADS="1")
HERE = Path(__file__).resolve().parent  # where the workers import cell_kill from


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    return corridor_scene(tmp_path_factory.mktemp("site_ray") / "scene")


@pytest.fixture(scope="module")
def local_run(scene):
    """The corridor mapped on a local Ray cluster of 2 CPUs, each task through cell_kill.run_cell:
    the first attempt at c001 ends its worker process partway through the training."""
    root = scene.parent
    marker = root / "c001_killed"
    path = os.pathsep.join(p for p in (str(HERE), os.environ.get("PYTHONPATH", "")) if p)
    env = {KILL_ENV: f"c001:{marker}", "OMP_NUM_THREADS": "1", "PYTHONPATH": path}
    ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False,
             runtime_env={"env_vars": env})
    try:
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(runners, "run_cell", killing_run_cell)
            summary = map_site(InputSpec(str(scene)), root / "site", "cpu", dict(SCHEDULE),
                               partition_config(cell_size=CELL_SIZE, overlap=OVERLAP))
    finally:
        ray.shutdown()
    return summary, marker


def test_a_local_ray_run_maps_a_working_site(local_run, scene):
    summary, _ = local_run
    assert summary.workers == 2 and sorted(summary.mapped) == ["c000", "c001"]
    assert not summary.failed and summary.kept == ()
    m = check_site(summary.site)
    assert all(c.status == "done" for c in m.cells)
    assert m.retrieval is not None and (summary.site / m.retrieval).is_file()
    frames = {f.name: f for f in read_frames(scene)}
    for cell, other in ((m.cells[0], m.cells[1]), (m.cells[1], m.cells[0])):
        loc = Localizer(m.map_path(cell), device="cpu")
        own = [n for n in cell.core_frames if n not in other.frames]
        for name in own[:: max(1, len(own) // 3)][:3]:
            f = frames[name]
            r = loc.localize(f.load_image(), f.K)
            assert r.ok, (cell.name, name, r.inliers)
            rot_deg, trans_m = pose_error(r.pose, f.pose)
            assert trans_m < 0.5 and rot_deg < 10.0, (cell.name, name, rot_deg, trans_m)


def test_a_killed_task_is_retried_and_leaves_no_partial_map(local_run):
    summary, marker = local_run
    assert marker.is_file(), "the first attempt at c001 was not killed"
    assert int(marker.read_text()) != os.getpid(), "a worker was killed, not this process"
    assert "c001" in summary.mapped and not summary.failed
    cells = summary.site / "cells"
    assert sorted(p.name for p in cells.iterdir()) == ["c000.acesel", "c000.pooled.safetensors",
                                                       "c001.acesel", "c001.pooled.safetensors"]
    check_map(cells / "c001.acesel")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _start_node(args, log: Path, temp_dir: str) -> subprocess.Popen:
    """`ray start ARGS --block` in a process group of its own (ended by its id); its files, and
    the address `ray start` records for later `ray.init()` calls, under `temp_dir`."""
    return subprocess.Popen([str(RAY), "start", *args, "--num-cpus", "1", "--block",
                             "--disable-usage-stats", "--temp-dir", temp_dir,
                             "--dashboard-agent-listen-port", str(_free_port()),
                             "--metrics-export-port", str(_free_port())],
                            stdout=log.open("w"), stderr=subprocess.STDOUT, env=ENV,
                            start_new_session=True)


def _cluster_cpus(address: str) -> float:
    r = subprocess.run([str(RAY), "status", "--address", address], capture_output=True,
                       text=True, env=ENV, timeout=60)
    for line in r.stdout.splitlines():
        if line.strip().endswith(" CPU") and "/" in line:
            return float(line.split("/")[1].split()[0])
    return 0.0


def _stop(nodes: list[subprocess.Popen]) -> None:
    """End each node's process group (what its `ray start` started), gracefully first."""
    for p in nodes:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGINT)
    for p in nodes:
        try:
            p.wait(timeout=30)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait(timeout=10)
    deadline = time.time() + 20
    for p in nodes:
        while True:
            try:
                os.killpg(p.pid, 0)
            except ProcessLookupError:
                break
            if time.time() > deadline:
                os.killpg(p.pid, signal.SIGKILL)
                break
            time.sleep(0.5)


def _cell_task_runs(address: str) -> tuple[dict, set]:
    """Where the cluster at `address` ran the cell tasks, from Ray's own task events (the GCS's,
    read through ray._private.state: the dashboard's state API is not installed; the site extra
    pins Ray): (task id, attempt) -> (node id, worker pid) of every attempt of run_cell that
    started, and the ids of the cluster's live nodes."""
    from ray._private.state import state

    ray.init(address=address, log_to_driver=False, logging_level="WARNING")
    try:
        nodes = {n["NodeID"] for n in ray.nodes() if n["Alive"]}
        deadline = time.time() + 30  # the workers report their events every second
        while True:
            runs = {}
            for e in state._get_all_task_events():
                if e.task_info.func_or_class_name.rsplit(".", 1)[-1] != "run_cell":
                    continue
                u = e.state_updates
                if u.node_id:
                    runs[(e.task_id.hex(), e.attempt_number)] = (u.node_id.hex(), u.worker_pid)
            if len(runs) >= 2 or time.time() > deadline:
                return runs, nodes
            time.sleep(1)
    finally:
        ray.shutdown()


def test_a_head_and_a_worker_node_map_through_ray_address(scene, tmp_path):
    """Two nodes of 1 CPU each (Ray keeps its own reachable address for the head even when
    given 127.0.0.1); the two cells run at once, one on each node: Ray's task events name the
    node and worker of each cell task."""
    port = _free_port()
    address = f"127.0.0.1:{port}"
    temp_dir = tempfile.mkdtemp(prefix="acesel-ray-", dir="/tmp")  # short: Ray's socket paths
    nodes = []
    try:
        nodes.append(_start_node(["--head", "--node-ip-address", "127.0.0.1", "--port", str(port),
                                  "--include-dashboard=false"],
                                 tmp_path / "head.log", temp_dir))
        deadline = time.time() + 90
        while _cluster_cpus(address) < 1:
            assert nodes[0].poll() is None and time.time() < deadline, (tmp_path / "head.log").read_text()[-2000:]
            time.sleep(1)
        nodes.append(_start_node(["--address", address], tmp_path / "worker.log", temp_dir))
        while _cluster_cpus(address) < 2:
            assert nodes[1].poll() is None and time.time() < deadline, (tmp_path / "worker.log").read_text()[-2000:]
            time.sleep(1)
        site = tmp_path / "site"
        r = run_cli("map", scene, "--output", site, "--site", "--ray-address", address, *FLAGS,
                    "--quiet", timeout=300)
        assert r.returncode == 0, r.stderr[-3000:]
        assert "2 cells: 2 mapped 2 at once on Ray, 0 kept, 0 failed" in r.stdout, r.stdout
        m = check_site(site)
        assert [c.status for c in m.cells] == ["done", "done"]
        runs, cluster = _cell_task_runs(address)
        assert len(cluster) == 2, cluster
        # one attempt per cell (none failed), each on a node of its own: both nodes mapped
        assert len(runs) == 2 and all(attempt == 0 for _, attempt in runs), runs
        assert {node for node, _ in runs.values()} == cluster, (runs, cluster)
        assert all(pid > 0 for _, pid in runs.values()), runs
    finally:
        _stop(nodes)
        shutil.rmtree(temp_dir, ignore_errors=True)
    for p in nodes:
        with pytest.raises(ProcessLookupError):
            os.killpg(p.pid, 0)
