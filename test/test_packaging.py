"""Packaging: the colcon (ament_python) install layout, the ament index, the params file, and
what a plain `pip install` puts on PATH (the acesel-* commands only, never `bin/map`). The lab
(lab/, distribution acesel-lab) is beside the product in the source tree but never in its
builds: colcon finds one package, the product's wheel holds no acesel_lab file and requires no
scikit-image, and the lab's own wheel carries the lab's commands."""
from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PKG = "acesel_ros"
SOURCES = ["package.xml", "setup.py", "setup.cfg", "pyproject.toml", "resource", "config",
           "launch", PKG, "lab"]  # lab/ too: a robot's clone of the repository holds it
ROS_EXECUTABLES = ["map", "localize", "evaluate", "localizer"]
# The contract's commands (more acesel-* commands may be added; no other names may be).
COMMANDS = {
    "acesel-map": "acesel_ros.cli.map:main",
    "acesel-localize": "acesel_ros.cli.localize:main",
    "acesel-evaluate": "acesel_ros.cli.evaluate:main",
    "acesel-export": "acesel_ros.cli.export:main",
    "acesel-align": "acesel_ros.cli.align:main",
    "acesel-localizer": "acesel_ros.ros.localizer_node:main",
}
LAB_COMMANDS = {  # the lab distribution's commands; never the product's
    "acesel-bench": "acesel_lab.bench.cli:main",
    "acesel-pretrain": "acesel_lab.pretrain:main",
    "acesel-demo": "acesel_lab.demo:main",
}
DUMMY_WEIGHTS = "weights/zz_packaging_test.safetensors"  # proves package_data is installed
TIMEOUT = 300


def _split_names(names) -> tuple[set[str], set[str]]:
    """(acesel-* commands, every other name); asserts the contract's commands are there and
    the lab's are not."""
    names = set(names)
    commands = {n for n in names if n.startswith("acesel-")}
    missing = set(COMMANDS) - commands
    assert not missing, f"missing commands: {sorted(missing)}"
    lab = commands & set(LAB_COMMANDS)
    assert not lab, f"lab commands in the product: {sorted(lab)}"
    return commands, names - commands


def _copy_source(dest: Path) -> Path:
    """Copy just what packaging needs (no .git, venvs or build output) into dest."""
    dest.mkdir(parents=True)
    skip = shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info")
    for name in SOURCES + ["README.md"]:
        src = ROOT / name
        if src.is_dir():
            shutil.copytree(src, dest / name, ignore=skip)
        elif src.is_file():
            shutil.copy2(src, dest / name)
        else:
            assert name == "README.md", f"packaging source {name} is missing"
    weights = dest / PKG / DUMMY_WEIGHTS
    weights.parent.mkdir(exist_ok=True)
    weights.write_bytes(b"\x08\x00\x00\x00\x00\x00\x00\x00{}      ")  # empty safetensors
    return dest


def _clean_env(**extra) -> dict:
    env = {k: v for k, v in os.environ.items()
           if k not in ("AMENT_PREFIX_PATH", "COLCON_PREFIX_PATH", "CMAKE_PREFIX_PATH",
                        "PYTHONPATH")}
    env.update(extra)
    return env


def _run(cmd, **kw) -> subprocess.CompletedProcess:
    return subprocess.run(cmd, capture_output=True, text=True, timeout=TIMEOUT, **kw)


# --------------------------------------------------------------------------- colcon build


@pytest.fixture(scope="module")
def colcon_ws(tmp_path_factory):
    colcon = shutil.which("colcon", path=str(Path(sys.executable).parent)) or shutil.which("colcon")
    if colcon is None:
        pytest.fail("colcon not found: install the test extra (pip install -e .[test])")
    ws = tmp_path_factory.mktemp("colcon_ws")
    _copy_source(ws / "src" / PKG)
    proc = _run([colcon, "--log-base", "log", "build", "--base-paths", "src",
                 "--build-base", "build", "--install-base", "install",
                 "--packages-select", PKG, "--event-handlers", "console_direct+"],
                cwd=ws, env=_clean_env(COLCON_HOME=str(ws / "colcon_home")))
    return ws, proc


def test_colcon_build_succeeds_without_implicit_installs(colcon_ws):
    ws, proc = colcon_ws
    assert proc.returncode == 0, proc.stdout[-4000:] + proc.stderr[-4000:]
    out = proc.stdout + proc.stderr
    # colcon-ros warns when it has to install the marker / package.xml itself
    assert "doesn't explicitly install" not in out, out[-4000:]
    prefix = ws / "install" / PKG
    assert (prefix / "share/ament_index/resource_index/packages" / PKG).is_file()
    assert (prefix / "share" / PKG / "package.xml").is_file()
    assert (prefix / "share" / PKG / "config/localizer.yaml").is_file()
    assert (prefix / "share" / PKG / "launch/localizer.launch.py").is_file()
    site = list((prefix / "lib").glob(f"python3*/site-packages/{PKG}"))
    assert len(site) == 1, site
    assert (site[0] / DUMMY_WEIGHTS).is_file(), "package_data weights/*.safetensors not installed"


def test_colcon_finds_one_package_and_installs_no_lab(colcon_ws):
    """lab/ inside the product's folder is not a second colcon package, and nothing of it is
    installed."""
    ws, _ = colcon_ws
    colcon = shutil.which("colcon", path=str(Path(sys.executable).parent)) or shutil.which("colcon")
    proc = _run([colcon, "list", "--names-only", "--base-paths", "src"], cwd=ws,
                env=_clean_env(COLCON_HOME=str(ws / "colcon_home")))
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split() == [PKG]
    installed = [p.relative_to(ws) for p in (ws / "install").rglob("*acesel_lab*")]
    assert not installed, installed


def test_colcon_puts_every_executable_in_lib_pkg(colcon_ws):
    ws, _ = colcon_ws
    lib = ws / "install" / PKG / "lib" / PKG
    found = [p.name for p in lib.iterdir() if os.access(p, os.X_OK)]
    assert len(found) == len(list(lib.iterdir())), "non-executable file in lib/acesel_ros"
    _, others = _split_names(found)
    assert others == set(ROS_EXECUTABLES)
    assert not (ws / "install" / PKG / "bin").exists()


def test_colcon_symlink_install(tmp_path):
    """`colcon build --symlink-install` (setup.py develop) gives the same executables."""
    colcon = shutil.which("colcon", path=str(Path(sys.executable).parent)) or shutil.which("colcon")
    assert colcon, "colcon not found: install the test extra (pip install -e .[test])"
    _copy_source(tmp_path / "src" / PKG)
    proc = _run([colcon, "--log-base", "log", "build", "--symlink-install", "--base-paths", "src",
                 "--packages-select", PKG], cwd=tmp_path,
                env=_clean_env(COLCON_HOME=str(tmp_path / "colcon_home")))
    assert proc.returncode == 0, proc.stdout[-4000:] + proc.stderr[-4000:]
    lib = tmp_path / "install" / PKG / "lib" / PKG
    _, others = _split_names(p.name for p in lib.iterdir())
    assert others == set(ROS_EXECUTABLES)
    proc = _run(["bash", "-c", 'source install/setup.bash && "$0" --help', str(lib / "map")],
                cwd=tmp_path, env=_clean_env())
    assert proc.returncode == 0 and "usage:" in proc.stdout.lower(), proc.stdout + proc.stderr


@pytest.mark.parametrize("name", ROS_EXECUTABLES)
def test_ros_executable_help_after_sourcing(colcon_ws, name):
    ws, _ = colcon_ws
    exe = ws / "install" / PKG / "lib" / PKG / name
    script = 'source install/setup.bash && "$0" --help'
    proc = _run(["bash", "-c", script, str(exe)], cwd=ws, env=_clean_env())
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "usage:" in proc.stdout.lower(), proc.stdout


def test_sourced_workspace_imports_installed_copy(colcon_ws):
    ws, _ = colcon_ws
    script = 'source install/setup.bash && "$0" -c "import acesel_ros; print(acesel_ros.__file__)"'
    proc = _run(["bash", "-c", script, sys.executable], cwd=ws, env=_clean_env())
    assert proc.returncode == 0, proc.stderr
    assert Path(proc.stdout.strip()).is_relative_to(ws / "install" / PKG), proc.stdout


def test_ament_index_finds_package_like_ros2_run(colcon_ws):
    ws, _ = colcon_ws
    prefix = ws / "install" / PKG
    code = ("import os, sys\n"
            "from ament_index_python.packages import get_package_prefix, "
            "get_package_share_directory\n"
            "p = get_package_prefix('acesel_ros')\n"
            "print(p)\n"
            "print(get_package_share_directory('acesel_ros'))\n"
            "exe = os.path.join(p, 'lib', 'acesel_ros', 'localizer')\n"  # where `ros2 run` looks
            "sys.exit(0 if os.access(exe, os.X_OK) else 3)\n")
    proc = _run([sys.executable, "-c", code], env=_clean_env(AMENT_PREFIX_PATH=str(prefix)))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    got_prefix, got_share = proc.stdout.split()
    assert Path(got_prefix) == prefix
    assert Path(got_share) == prefix / "share" / PKG


# --------------------------------------------------------------------------- pip


def _pip_build_flags(minimum=(70, 1)) -> list[str]:
    """Build offline with this interpreter's setuptools when it can make wheels by itself (and
    is at least `minimum`)."""
    try:
        import setuptools
        major, minor = (int(x) for x in setuptools.__version__.split(".")[:2])
        if (major, minor) >= minimum:
            return ["--no-build-isolation", "--no-index"]
    except Exception:  # noqa: BLE001 - fall back to an isolated build
        pass
    return []


@pytest.fixture(scope="module")
def wheel(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("wheel")
    src = _copy_source(tmp / "src")
    proc = _run([sys.executable, "-m", "pip", "wheel", "--no-deps", *_pip_build_flags(),
                 "-w", str(tmp / "dist"), str(src)], env=_clean_env())
    assert proc.returncode == 0, proc.stdout[-4000:] + proc.stderr[-4000:]
    wheels = list((tmp / "dist").glob("acesel_ros-*.whl"))
    assert len(wheels) == 1, wheels
    return wheels[0]


def _console_scripts(entry_points_txt: str) -> dict[str, str]:
    scripts, section = {}, None
    for line in entry_points_txt.splitlines():
        line = line.strip()
        if line.startswith("["):
            section = line.strip("[]")
        elif "=" in line and section == "console_scripts":
            name, target = (s.strip() for s in line.split("=", 1))
            scripts[name] = target
    return scripts


def test_wheel_declares_only_acesel_commands(wheel):
    with zipfile.ZipFile(wheel) as zf:
        names = zf.namelist()
        ep = next(n for n in names if n.endswith(".dist-info/entry_points.txt"))
        scripts = _console_scripts(zf.read(ep).decode())
    _, others = _split_names(scripts)
    assert not others, f"pip would put these on PATH: {sorted(others)}"
    assert {k: scripts[k] for k in COMMANDS} == COMMANDS
    assert not [n for n in names if ".data/scripts/" in n or ".data/data/lib/" in n]
    assert f"{PKG}/{DUMMY_WEIGHTS}" in names
    data = {n.split(".data/data/", 1)[1] for n in names if ".data/data/" in n}
    assert data == {"share/ament_index/resource_index/packages/acesel_ros",
                    "share/acesel_ros/package.xml", "share/acesel_ros/config/localizer.yaml",
                    "share/acesel_ros/config/fastdds_shm.xml",
                    "share/acesel_ros/launch/localizer.launch.py"}


def _requires(whl) -> list[str]:
    with zipfile.ZipFile(whl) as zf:
        meta = zf.read(next(n for n in zf.namelist() if n.endswith(".dist-info/METADATA")))
    return re.findall(r"^Requires-Dist: (.+)$", meta.decode(), re.M)


def test_wheel_metadata_pins_torch(wheel):
    requires = _requires(wheel)
    torch = [r for r in requires if re.match(r"torch\b", r)]
    assert torch == ["torch==2.13.0"], requires


def test_wheel_carries_no_lab(wheel):
    """No acesel_lab file, no scikit-image requirement; the lab only behind the `lab` extra."""
    with zipfile.ZipFile(wheel) as zf:
        names = zf.namelist()
    assert not [n for n in names if "acesel_lab" in n or n.startswith("lab/")], names
    tops = {n.split("/")[0] for n in names}
    assert {t for t in tops if not t.endswith((".dist-info", ".data"))} == {PKG}, tops
    requires = _requires(wheel)
    base = [r for r in requires if "extra ==" not in r]
    assert not [r for r in base if re.match(r"(scikit[-_]image|acesel[-_]lab)\b", r, re.I)], base
    lab = [r for r in requires if re.search(r"""extra == ["']lab["']""", r)]
    assert len(lab) == 1 and re.match(r"acesel-lab @ file://\S+/lab\b", lab[0]), requires


@pytest.fixture(scope="module")
def lab_wheel(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("lab_wheel")
    src = _copy_source(tmp / "src") / "lab"
    proc = _run([sys.executable, "-m", "pip", "wheel", "--no-deps", *_pip_build_flags((77, 0)),
                 "-w", str(tmp / "dist"), str(src)], env=_clean_env())
    assert proc.returncode == 0, proc.stdout[-4000:] + proc.stderr[-4000:]
    wheels = list((tmp / "dist").glob("acesel_lab-*.whl"))
    assert len(wheels) == 1, wheels
    return wheels[0]


def test_lab_wheel_holds_the_lab_and_its_commands(lab_wheel):
    with zipfile.ZipFile(lab_wheel) as zf:
        names = zf.namelist()
        ep = next(n for n in names if n.endswith(".dist-info/entry_points.txt"))
        scripts = _console_scripts(zf.read(ep).decode())
    assert scripts == LAB_COMMANDS
    tops = {n.split("/")[0] for n in names}
    assert {t for t in tops if not t.endswith(".dist-info")} == {"acesel_lab"}, tops
    assert "acesel_lab/diagnostics/encoder_probe.py" in names
    requires = _requires(lab_wheel)
    assert {re.split(r"[ ;<>=!@\[]", r)[0].lower().replace("_", "-") for r in requires} >= {
        "acesel-ros", "scikit-image"}, requires


@pytest.mark.parametrize("mode", ["wheel", "editable"])
def test_pip_install_puts_only_acesel_commands_in_bin(wheel, tmp_path, mode):
    prefix = tmp_path / "prefix"
    if mode == "wheel":
        target = [str(wheel)]
        flags = ["--no-index"]
    else:
        target = ["-e", str(_copy_source(tmp_path / "src"))]
        flags = _pip_build_flags()
    proc = _run([sys.executable, "-m", "pip", "install", "--no-deps", *flags,
                 "--prefix", str(prefix), *target], env=_clean_env())
    assert proc.returncode == 0, proc.stdout[-4000:] + proc.stderr[-4000:]
    _, others = _split_names(p.name for p in (prefix / "bin").iterdir())
    assert not others, f"pip put these on PATH: {sorted(others)}"
    assert not (prefix / "lib" / PKG).exists()


# --------------------------------------------------------------------------- metadata


def test_manifest_and_versions_agree():
    root = ET.parse(ROOT / "package.xml").getroot()
    assert root.get("format") == "3"
    assert root.findtext("name") == PKG
    assert root.findtext("export/build_type") == "ament_python"
    exec_deps = {e.text for e in root.findall("exec_depend")}
    assert {"rclpy", "sensor_msgs", "geometry_msgs", "nav_msgs", "diagnostic_msgs", "std_msgs",
            "rcl_interfaces", "lifecycle_msgs", "std_srvs", "launch", "launch_ros",
            "python3-numpy", "python3-opencv", "python3-torch"} <= exec_deps
    assert "python3-skimage" not in exec_deps  # the lab's dependency, never the node's
    init = (ROOT / PKG / "__init__.py").read_text()
    version = re.search(r'^__version__ = "([^"]+)"', init, re.M).group(1)
    assert root.findtext("version") == version
    assert (ROOT / "resource" / PKG).is_file()


def test_every_imported_ros_package_is_declared():
    """Top-level imports of ROS packages (rclpy, *_msgs, *_srvs, *_interfaces, launch,
    launch_ros, ament_index_python) in the package and the launch file are exec_depends."""
    import ast
    ros = re.compile(r"^(rclpy|launch|launch_ros|ament_index_python|\w+_(msgs|srvs|interfaces))$")
    imported = set()
    for path in [*(ROOT / PKG).rglob("*.py"), *(ROOT / "launch").glob("*.py")]:
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                     else [node.module] if isinstance(node, ast.ImportFrom) and node.module
                     and node.level == 0 else [])
            imported |= {n.split(".")[0] for n in names if ros.match(n.split(".")[0])}
    root = ET.parse(ROOT / "package.xml").getroot()
    declared = {e.text for e in root.findall("exec_depend")}
    assert {"rclpy", "lifecycle_msgs", "std_srvs", "rcl_interfaces", "launch_ros"} <= imported
    assert imported <= declared, f"imported but not in package.xml: {sorted(imported - declared)}"


def test_params_file_defaults():
    import yaml  # PyYAML comes with rclpy
    doc = yaml.safe_load((ROOT / "config" / "localizer.yaml").read_text())
    params = doc["localizer"]["ros__parameters"]
    assert params == {
        "map_path": "", "encoder_path": "", "map_frame": "map", "min_inliers": 100,
        "device": "auto", "max_rate_hz": 5.0, "publish_initialpose": False,
        "image_height": 0, "image_transport": "raw", "image_qos": "auto", "base_frame": "",
        "camera_to_base": [0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0],
        "autostart": True, "relocalize_timeout_s": 5.0,
        "map_alignment": [0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0], "map_alignment_scale": 1.0,
        "covariance_scale": 1.0, "min_position_std_m": 0.0, "min_rotation_std_deg": 0.0,
        "gate_min_inliers": 0, "gate_max_jump_m": 0.5, "gate_max_jump_deg": 10.0,
        "gate_confirm_frames": 0, "site_max_loaded_cells": 4, "site_cells_per_query": 2,
        "site_prior_margin_m": 1.0, "site_stop_inliers": 200, "site_cells_per_frame": 1,
        "site_cell_heads": False,
    }
    for name in ("camera_to_base", "map_alignment"):
        assert all(isinstance(v, float) for v in params[name])  # ROS double array
    for name in ("max_rate_hz", "relocalize_timeout_s", "map_alignment_scale",
                 "covariance_scale", "min_position_std_m", "min_rotation_std_deg",
                 "gate_max_jump_m", "gate_max_jump_deg", "site_prior_margin_m"):
        assert isinstance(params[name], float), name
