"""launch/localizer.launch.py without launch/launch_ros (no wheels of them here): it compiles,
setup.py installs it to share/acesel_ros/launch, it starts the `localizer` executable of
acesel_ros with the shipped params file, and its wiring (arguments -> Node) is checked against
small stand-ins for the launch API it uses."""
from __future__ import annotations

import importlib.util
import py_compile
import runpy
import sys
import types
from pathlib import Path

import pytest
import setuptools

from acesel_ros.ros.node_config import defaults

ROOT = Path(__file__).resolve().parents[1]
LAUNCH = ROOT / "launch" / "localizer.launch.py"


def load_launch_module():
    spec = importlib.util.spec_from_file_location("localizer_launch", LAUNCH)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)  # launch / launch_ros are imported only when generating
    return mod


@pytest.fixture(scope="module")
def setup_kwargs():
    """What setup.py passes to setuptools.setup (setup.py run with setup() stubbed out)."""
    captured = {}
    real = setuptools.setup
    argv = sys.argv
    setuptools.setup = lambda **kw: captured.update(kw)
    sys.argv = ["setup.py"]
    try:
        runpy.run_path(str(ROOT / "setup.py"), run_name="__main__")
    finally:
        setuptools.setup, sys.argv = real, argv
    return captured


def test_compiles(tmp_path):
    py_compile.compile(str(LAUNCH), cfile=str(tmp_path / "launch.pyc"), doraise=True)


def test_setup_installs_launch_file_and_config(setup_kwargs):
    files = {dest: srcs for dest, srcs in setup_kwargs["data_files"]}
    assert files["share/acesel_ros/launch"] == ["launch/localizer.launch.py"]
    assert files["share/acesel_ros/config"] == ["config/localizer.yaml",
                                                "config/fastdds_shm.xml"]
    for srcs in files.values():
        for src in srcs:
            assert (ROOT / src).is_file(), src
    mod = load_launch_module()
    assert (mod.PACKAGE, mod.EXECUTABLE) == ("acesel_ros", "localizer")
    # `localizer` is the node's ROS executable, and the default params file is installed
    setup_text = (ROOT / "setup.py").read_text()
    assert '"localizer = acesel_ros.ros.localizer_node:main"' in setup_text
    assert mod.DEFAULT_PARAMS.replace("\\", "/") in files["share/acesel_ros/config"]
    assert setup_kwargs["name"] == mod.PACKAGE


def test_node_parameters_from_the_shipped_file_for_any_namespace(tmp_path):
    mod = load_launch_module()
    shipped = str(ROOT / "config" / "localizer.yaml")
    for ns in ("", "robot1", "/fleet/robot2"):
        assert mod.node_parameters(shipped, ns) == defaults()
    got = mod.node_parameters(shipped, "robot1", map_path="/maps/a.acesel", autostart="false")
    assert got == dict(defaults(), map_path="/maps/a.acesel", autostart=False)
    f = tmp_path / "p.yaml"
    f.write_text("/**:\n  ros__parameters:\n    min_inliers: 50\n    device: cpu\n"
                 "/robot1/localizer:\n  ros__parameters:\n    min_inliers: 70\n"
                 "other_node:\n  ros__parameters:\n    min_inliers: 1\n")
    assert mod.node_parameters(str(f), "robot1") == {"min_inliers": 70, "device": "cpu"}
    assert mod.node_parameters(str(f), "") == {"min_inliers": 50, "device": "cpu"}
    with pytest.raises(ValueError, match="autostart must be true or false"):
        mod.node_parameters(shipped, autostart="maybe")


class _Recorder:
    def __init__(self, *args, **kwargs):
        self.args, self.kwargs = args, kwargs


def _stub_launch(monkeypatch, share: Path):
    """Minimal stand-ins for ament_index_python, launch and launch_ros."""
    class LaunchConfiguration:
        def __init__(self, name):
            self.name = name

        def perform(self, context):
            return context[self.name]

    mods = {
        "ament_index_python": types.ModuleType("ament_index_python"),
        "ament_index_python.packages": types.SimpleNamespace(
            get_package_share_directory=lambda pkg: str(share)),
        "launch": types.SimpleNamespace(LaunchDescription=_Recorder),
        "launch.actions": types.SimpleNamespace(DeclareLaunchArgument=_Recorder,
                                                OpaqueFunction=_Recorder),
        "launch.substitutions": types.SimpleNamespace(LaunchConfiguration=LaunchConfiguration),
        "launch_ros": types.ModuleType("launch_ros"),
        "launch_ros.actions": types.SimpleNamespace(Node=_Recorder),
    }
    for name, mod in mods.items():
        monkeypatch.setitem(sys.modules, name, mod)


def test_generated_description_wires_arguments_into_the_node(monkeypatch, tmp_path):
    share = tmp_path / "share" / "acesel_ros"
    (share / "config").mkdir(parents=True)
    (share / "config" / "localizer.yaml").write_text(
        (ROOT / "config" / "localizer.yaml").read_text())
    _stub_launch(monkeypatch, share)
    mod = load_launch_module()
    desc = mod.generate_launch_description()
    actions = desc.args[0]
    declared = {a.args[0]: a.kwargs["default_value"] for a in actions[:-1]}
    assert declared == {"namespace": "", "params_file": str(share / "config/localizer.yaml"),
                        "map_path": "", "autostart": "", "image": "image",
                        "camera_info": "camera_info", "fastdds_profile": "",
                        "fastdds_transports": ""}
    make_node = actions[-1].kwargs["function"]
    context = dict(declared, namespace="robot1", map_path="/maps/m.acesel",
                   image="/cam/image_raw")
    (node,) = make_node(context)
    kw = node.kwargs
    assert (kw["package"], kw["executable"], kw["name"], kw["namespace"]) == (
        "acesel_ros", "localizer", "localizer", "robot1")
    assert kw["parameters"] == [dict(defaults(), map_path="/maps/m.acesel")]
    assert kw["remappings"] == [("image", "/cam/image_raw"), ("camera_info", "camera_info")]
    assert kw["additional_env"] == {}
    (share / "config" / "fastdds_shm.xml").write_text("<profiles/>")
    (node,) = make_node(dict(context, fastdds_profile="shm", fastdds_transports="LARGE_DATA"))
    assert node.kwargs["additional_env"] == {
        "FASTRTPS_DEFAULT_PROFILES_FILE": str(share / "config" / "fastdds_shm.xml"),
        "FASTDDS_BUILTIN_TRANSPORTS": "LARGE_DATA"}
    for bad, says in ((dict(fastdds_profile="/no/such.xml"), "/no/such.xml: no such file"),
                      (dict(fastdds_transports="TCP"), "fastdds_transports must be one of")):
        with pytest.raises(ValueError, match=says):
            make_node(dict(context, **bad))
