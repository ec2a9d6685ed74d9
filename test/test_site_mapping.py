"""site/mapping.py in this process (workers 0) and its command: resume (a second run maps
nothing and keeps the tasks' pooled vectors, a damaged one is encoded again to the same
descriptors, a changed frame list maps only its cell), a cell failing twice, the Ray connection's
choices (a stand-in `ray` module), the errors of `acesel-map --site`. Ray itself:
test_site_ray.py."""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
import types
from collections import namedtuple

import numpy as np
import pytest

from acesel_ros.cli import map as map_cli
from acesel_ros.core import trainer
from acesel_ros.core.config import partition_config
from acesel_ros.core.mapfile import load_tensors
from acesel_ros.core.errors import InputError
from acesel_ros.site import runners
from acesel_ros.site.cell_task import InputSpec
from acesel_ros.site.manifest import check_site, read_site
from acesel_ros.site.mapping import map_site
from acesel_ros.site.pooled import read_pooled
from acesel_ros.site.describe import GEM_P
from site_scene import CELL_SIZE, FLAGS, OVERLAP, SCHEDULE, corridor_scene

PART = partition_config(cell_size=CELL_SIZE, overlap=OVERLAP)


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    return corridor_scene(tmp_path_factory.mktemp("site_mapping") / "scene")


@pytest.fixture
def trainings(monkeypatch):
    """Every train_map call's cell (its map's stem), in order."""
    calls = []
    real = trainer.train_map

    def counting(frames, output, *args, **kwargs):
        calls.append(os.path.basename(str(output)).split(".")[0])
        return real(frames, output, *args, **kwargs)

    monkeypatch.setattr(trainer, "train_map", counting)
    return calls


def _descriptors(site):
    """The site's retrieval descriptors, by frame name order (float32)."""
    t, _ = load_tensors(site / "retrieval.safetensors")
    return t["descriptors"].float().numpy()


def _mtimes(site):
    return {p.name: p.stat().st_mtime_ns for p in (site / "cells").iterdir()}


def _drop_frame(scene, name):
    for sub, ext in (("rgb", ".png"), ("poses", ".txt"), ("calibration", ".txt"), ("depth", ".npy")):
        (scene / sub / f"{name}{ext}").unlink()


def test_resume_maps_only_what_changed(scene, tmp_path, trainings):
    import torch

    torch.set_num_threads(1)
    work = tmp_path / "scene"
    shutil.copytree(scene, work)
    site = tmp_path / "site"
    # the first run through the command, in a process of its own: workers 0 never imports Ray
    code = ("import sys; from acesel_ros.cli.map import main; "
            "rc = main(sys.argv[1:]); assert 'ray' not in sys.modules, 'ray imported'; sys.exit(rc)")
    r = subprocess.run([sys.executable, "-c", code, str(work), "--output", str(site), "--site",
                        "--workers", "0", *FLAGS], capture_output=True, text=True, timeout=300,
                       env=dict(os.environ, OMP_NUM_THREADS="1"))
    assert r.returncode == 0, r.stderr
    assert "2 cells: 2 mapped in this process, 0 kept, 0 failed" in r.stdout, r.stdout
    first = read_site(site)
    before = _mtimes(site)
    assert sorted(before) == ["c000.acesel", "c000.pooled.safetensors", "c001.acesel",
                              "c001.pooled.safetensors"]
    assert "retrieval:" not in r.stdout, r.stdout  # the tasks pooled every frame
    first_desc = _descriptors(site)

    # kept cells keep their pooled vectors; a damaged file is refused and its frames encoded
    # here, to the same descriptors
    (site / "cells" / "c000.pooled.safetensors").write_bytes(b"not a safetensors file")
    lines = []
    again = map_site(InputSpec(str(work)), site, "cpu", dict(SCHEDULE), PART, workers=0,
                     log=lines.append)
    assert trainings == [] and again.kept == ("c000", "c001") and again.mapped == ()
    assert any(line.startswith("cell c000: pooled vectors file ") and "its frames are encoded "
               "again here" in line for line in lines), lines
    core = len(first.cell("c000").core_frames)
    assert f"retrieval: {core} of {len(first_desc)} frames encoded in this process" in lines
    np.testing.assert_allclose(_descriptors(site), first_desc, atol=2e-3)
    (site / "cells" / "c000.pooled.safetensors").unlink()
    del before["c000.pooled.safetensors"]
    assert _mtimes(site) == before
    assert read_site(site).cells == first.cells

    # a frame of c001's own, far from c000: only c001 changes
    c000 = set(first.cell("c000").frames)
    gone = next(n for n in first.cell("c001").core_frames if n not in c000)
    _drop_frame(work, gone)
    third = map_site(InputSpec(str(work)), site, "cpu", dict(SCHEDULE), PART, workers=0)
    assert trainings == ["c001"]
    assert third.mapped == ("c001",) and third.kept == ("c000",)
    after = _mtimes(site)
    assert after["c000.acesel"] == before["c000.acesel"]
    assert after["c001.acesel"] != before["c001.acesel"]
    assert after["c001.pooled.safetensors"] != before["c001.pooled.safetensors"]
    assert gone not in read_pooled(site / "cells" / "c001.pooled.safetensors", first.encoder_sha256,
                                   SCHEDULE["image_height"], GEM_P)
    m = check_site(site)
    assert gone not in m.cell("c001").frames
    assert m.cell("c000") == first.cell("c000")
    assert m.cell("c001").frames_sha256 != first.cell("c001").frames_sha256

    # another mapping configuration: every cell again
    trainings.clear()
    fourth = map_site(InputSpec(str(work)), site, "cpu", {**SCHEDULE, "seed": 1}, PART, workers=0)
    assert sorted(trainings) == ["c000", "c001"] and fourth.kept == ()


def test_a_cell_that_fails_twice_is_marked_and_the_others_finish(scene, tmp_path, monkeypatch,
                                                                 capsys):
    import torch

    torch.set_num_threads(1)
    calls = []
    real = trainer.train_map

    def failing(frames, output, *args, **kwargs):
        calls.append(os.path.basename(str(output)))
        if os.path.basename(str(output)) == "c000.acesel":
            raise RuntimeError("no features\nat all")
        return real(frames, output, *args, **kwargs)

    monkeypatch.setattr(trainer, "train_map", failing)
    site = tmp_path / "site"
    rc = map_cli.main([str(scene), "--output", str(site), "--site", "--workers", "0", "--quiet", *FLAGS])
    err = capsys.readouterr().err
    assert rc == 1
    assert calls.count("c000.acesel") == 2 and calls.count("c001.acesel") == 1
    assert "cell c000 failed twice: RuntimeError: no features at all" in err, err
    m = check_site(site)
    c0, c1 = m.cell("c000"), m.cell("c001")
    assert (c0.status, c0.error) == ("failed", "RuntimeError: no features at all")
    assert c1.status == "done" and not (site / "cells" / "c000.acesel").exists()
    assert sorted(p.name for p in (site / "cells").iterdir()) == ["c001.acesel",
                                                                   "c001.pooled.safetensors"]


def test_command_errors_are_one_line(scene, tmp_path, monkeypatch, capsys):
    def run(*args):
        rc = map_cli.main([str(scene), "--output", str(tmp_path / "site"), "--quiet", *args])
        return rc, capsys.readouterr().err.strip()

    rc, err = run("--site", "--cell-size", "0", "--overlap", "0")
    assert rc == 2 and "--cell-size" in err and "\n" not in err
    rc, err = run("--site", "--cell-size", "2", "--overlap", "3")
    assert rc == 2 and "--overlap" in err
    rc, err = run("--site", "--workers", "-1")
    assert rc == 2 and "--workers" in err
    rc, err = run("--workers", "2")
    assert rc == 2 and "--workers: site options given without --site" in err
    rc, err = run("--up", "0,0,1")
    assert rc == 2 and "--up: site options given without --site" in err
    rc, err = run("--site", "--workers", "0", "--up", "0,0")
    assert rc == 2 and "--up: expected three numbers X,Y,Z" in err and "\n" not in err
    monkeypatch.setitem(sys.modules, "ray", None)  # as if Ray were not installed
    rc, err = run("--site", "--workers", "2")
    assert rc == 2 and "\n" not in err
    assert "install the site extra" in err and "--workers 0" in err, err
    (tmp_path / "site").mkdir()
    (tmp_path / "site" / "notes.txt").write_text("mine")
    rc, err = run("--site", "--workers", "0", *FLAGS)
    assert rc == 2 and "not a site folder" in err
    assert (tmp_path / "site" / "notes.txt").read_text() == "mine"


class FakeRay(types.ModuleType):
    """A stand-in for the ray module: records init / shutdown and runs remote calls at once,
    counting how many were in flight together."""

    def __init__(self, initialized=False, cpus=3):
        super().__init__("ray")
        self.initialized, self.cpus, self.inits, self.shutdowns = initialized, cpus, [], 0
        self.in_flight = self.most_in_flight = 0
        self.exceptions = types.SimpleNamespace(RayError=RuntimeError)

    def is_initialized(self):
        return self.initialized

    def init(self, **kwargs):
        self.inits.append(kwargs)
        self.initialized = True

    def shutdown(self):
        self.shutdowns += 1

    def cluster_resources(self):
        return {"CPU": float(self.cpus)}

    def remote(self, fn):
        fake = self

        class Remote:
            def options(self, **opts):
                fake.options = opts
                return self

            def remote(self, task):
                fake.in_flight += 1
                fake.most_in_flight = max(fake.most_in_flight, fake.in_flight)
                return (fn, task)

        return Remote()

    def wait(self, refs, num_returns=1):
        return refs[:num_returns], refs[num_returns:]

    def get(self, ref):
        self.in_flight -= 1
        fn, task = ref
        return fn(task)


def test_ray_connection_local_address_environment_or_already_there(monkeypatch):
    fake = FakeRay()
    monkeypatch.setitem(sys.modules, "ray", fake)
    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    with runners.ray_cluster(None) as cluster:
        assert cluster.cpus == 3
    assert fake.inits[-1]["num_cpus"] == os.cpu_count() and fake.inits[-1]["address"] == "local"
    assert fake.shutdowns == 1
    fake.initialized = False
    monkeypatch.setenv("RAY_ADDRESS", "10.0.0.1:6379")
    with runners.ray_cluster(None):
        pass
    assert fake.inits[-1]["address"] == "10.0.0.1:6379" and "num_cpus" not in fake.inits[-1]
    fake.initialized = False
    with runners.ray_cluster("127.0.0.1:7000"):
        pass
    assert fake.inits[-1]["address"] == "127.0.0.1:7000"
    n = len(fake.inits)
    with runners.ray_cluster("ignored:1"):  # this process is connected already: used as it is
        pass
    assert len(fake.inits) == n and fake.shutdowns == 3
    monkeypatch.setitem(sys.modules, "ray", None)
    with pytest.raises(InputError, match="site extra"):
        with runners.ray_cluster(None):
            pass


def test_concurrency_and_retry_options(monkeypatch):
    assert runners.concurrent_tasks(None, 8, 3) == 3
    assert runners.concurrent_tasks(None, 2, 5) == 2
    assert runners.concurrent_tasks(4, 2, 5) == 4
    assert runners.concurrent_tasks(1, 16, 5) == 1
    fake = FakeRay(initialized=True)
    monkeypatch.setitem(sys.modules, "ray", fake)
    ran = []
    Task = namedtuple("Task", "name")

    def run_cell(task):
        ran.append(task.name)
        if task.name == "bad":
            raise RuntimeError("boom")
        return types.SimpleNamespace(name=task.name)

    monkeypatch.setattr(runners, "run_cell", run_cell)
    done, failed = [], []
    runners.run_on_ray([Task(n) for n in ("a", "b", "bad", "c", "d")], 2, 0, lambda r: done.append(r.name),
                       lambda name, err: failed.append((name, err)))
    assert fake.options["max_retries"] == runners.ATTEMPTS - 1 and fake.options["retry_exceptions"]
    assert fake.options["num_gpus"] == 0
    assert fake.most_in_flight == 2 and ran == ["a", "b", "bad", "c", "d"]
    assert done == ["a", "b", "c", "d"] and failed[0][1] == "RuntimeError: boom"


def test_frames_digest_follows_names_poses_intrinsics_and_content(scene):
    from dataclasses import replace

    from acesel_ros.data.registry import read_frames
    from acesel_ros.site.mapping import frames_digest

    frames = read_frames(scene)[:5]
    base = frames_digest(frames)
    assert len(base) == 64 and frames_digest(read_frames(scene)[:5]) == base
    shifted = frames[0].pose.copy()
    shifted[0, 3] += 1e-6
    assert frames_digest([replace(frames[0], pose=shifted)] + frames[1:]) != base
    assert frames_digest([replace(frames[0], K=frames[0].K * 1.001)] + frames[1:]) != base
    assert frames_digest([replace(frames[0], load_depth=None)] + frames[1:]) != base
    assert frames_digest([replace(frames[0], name="other")] + frames[1:]) != base
    assert frames_digest(frames[1:]) != base and frames_digest(frames[::-1]) != base
    # the content: an image re-exported under the same name and pose, one pixel changed
    img = frames[0].load_image().copy()
    img.flat[0] ^= 1
    assert frames_digest([replace(frames[0], load_image=lambda: img)] + frames[1:]) != base
    depth = frames[0].load_depth() * 1.01
    assert frames_digest([replace(frames[0], load_depth=lambda: depth)] + frames[1:]) != base


def test_every_site_and_cli_module_imports_without_ray():
    """Ray only inside functions: with `import ray` failing, every module of site/ and cli/
    imports, and none loads Ray."""
    code = ("import importlib, pkgutil, sys; sys.modules['ray'] = None\n"
            "import acesel_ros.site, acesel_ros.cli\n"
            "for pkg in (acesel_ros.site, acesel_ros.cli):\n"
            "    for m in pkgutil.walk_packages(pkg.__path__, pkg.__name__ + '.'):\n"
            "        importlib.import_module(m.name)\n"
            "assert sys.modules['ray'] is None\n"
            "print(sorted(n for n in sys.modules if n.startswith('acesel_ros.site.')))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "acesel_ros.site.mapping" in r.stdout and "acesel_ros.site.runners" in r.stdout


def test_the_site_extra_pins_the_installed_ray():
    import re
    from pathlib import Path

    import ray

    setup = (Path(__file__).resolve().parents[1] / "setup.py").read_text()
    pinned = re.search(r'"site": \["ray==([0-9.]+)"\]', setup)
    assert pinned, "setup.py has no site extra pinning ray"
    assert ray.__version__ == pinned.group(1)
