"""Layering: core/, io/, data/, site/ and cli/ import without rclpy (only acesel_ros.ros may use
it); each layer loads only itself and the layers below it; the product (every acesel_ros module)
never loads the lab (acesel_lab) nor its dependencies (scikit-image); every lab module imports,
without rclpy.

Modules are discovered with pkgutil, so new ones are covered; a module that fails to import
fails the test (nothing is skipped)."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LAB_ROOT = ROOT / "lab"  # the lab distribution's folder: acesel_lab lives in it
LAYERS = ["acesel_ros.core", "acesel_ros.io", "acesel_ros.data", "acesel_ros.site",
          "acesel_ros.cli"]
LAB_ONLY = ["acesel_lab", "skimage"]  # what a robot's install must never load

# Imports every module under each root in turn; after each import records whether any of the
# watched modules (argv[1], comma separated) is loaded, and which.
CHECKER = r"""
import importlib, json, pkgutil, sys, traceback
watch = sys.argv[1].split(",")
def hits():
    return [w for w in watch if w in sys.modules]
rows = []
for root in sys.argv[2:]:
    try:
        pkg = importlib.import_module(root)
    except Exception:
        rows.append([root, None, traceback.format_exc(limit=3)]); continue
    rows.append([root, bool(hits()), ",".join(hits())])
    errors = []
    found = pkgutil.walk_packages(pkg.__path__, root + ".", onerror=errors.append)
    for info in sorted(found, key=lambda m: m.name):
        try:
            importlib.import_module(info.name)
            rows.append([info.name, bool(hits()), ",".join(hits())])
        except Exception:
            rows.append([info.name, None, traceback.format_exc(limit=3)])
    rows.extend([name, None, "walk_packages could not import it"] for name in errors)
print(json.dumps(rows))
"""


def _check(roots, extra_path=None, watch=("rclpy",)):
    env = dict(os.environ)
    paths = [str(ROOT), str(LAB_ROOT)] + ([str(extra_path)] if extra_path else [])
    env["PYTHONPATH"] = os.pathsep.join(paths + [env.get("PYTHONPATH", "")])
    proc = subprocess.run([sys.executable, "-c", CHECKER, ",".join(watch), *roots],
                          capture_output=True, text=True, timeout=300, env=env, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-4000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _on_disk(base: Path, package: str) -> set[str]:
    """Dotted names of every .py file under base/package (package/__init__.py as `package`)."""
    return {".".join(p.relative_to(base).with_suffix("").parts).removesuffix(".__init__")
            for p in (base / package.replace(".", "/")).rglob("*.py")}


def _assert_all_imported(rows):
    broken = {name: err for name, loaded, err in rows if loaded is None}
    assert not broken, "modules failed to import:\n" + "\n".join(f"{k}: {v}" for k, v in broken.items())


def test_engine_io_data_and_cli_never_import_rclpy():
    rows = _check(LAYERS)
    _assert_all_imported(rows)
    first = next((name for name, loaded, _ in rows if loaded), None)
    assert first is None, f"importing {first} pulled in rclpy (only acesel_ros.ros may use it)"
    names = {name for name, _, _ in rows}
    expected = {"acesel_ros.core.errors", "acesel_ros.core.geometry", "acesel_ros.core.frames",
                "acesel_ros.cli.map", "acesel_ros.cli.localize", "acesel_ros.cli.evaluate",
                "acesel_ros.cli.export", "acesel_ros.io.image", "acesel_ros.io.camera_info",
                "acesel_ros.data.bag.reader"}
    assert expected <= names, f"discovery missed {sorted(expected - names)}"
    # every .py file under the layers was imported (guards against a discovery that finds nothing)
    on_disk = set().union(*(_on_disk(ROOT, layer) for layer in LAYERS))
    assert on_disk <= names, f"not imported: {sorted(on_disk - names)}"


def test_product_never_loads_the_lab_nor_scikit_image():
    """Every acesel_ros module, the ROS node's included, imported with the lab importable."""
    rows = _check(["acesel_ros"], watch=LAB_ONLY)
    _assert_all_imported(rows)
    first = next(((name, what) for name, loaded, what in rows if loaded), None)
    assert first is None, f"importing {first[0]} loaded {first[1]} (the product never uses the lab)"
    names = {name for name, _, _ in rows}
    assert {"acesel_ros.ros.localizer_node", "acesel_ros.cli.map", "acesel_ros.core.trainer"} <= names
    on_disk = _on_disk(ROOT, "acesel_ros")
    assert on_disk <= names, f"not imported: {sorted(on_disk - names)}"
    assert not any(n.startswith("acesel_lab") for n in names)


def test_lab_modules_import_without_rclpy():
    rows = _check(["acesel_lab"])
    _assert_all_imported(rows)
    first = next((name for name, loaded, _ in rows if loaded), None)
    assert first is None, f"importing {first} pulled in rclpy (lab modules load it only when run)"
    names = {name for name, _, _ in rows}
    expected = {"acesel_lab.scenes.families", "acesel_lab.scenes.synthetic", "acesel_lab.pretrain",
                "acesel_lab.demo", "acesel_lab.bench.cli", "acesel_lab.bench.report",
                "acesel_lab.diagnostics.encoder_probe", "acesel_lab.diagnostics.bench_node"}
    assert expected <= names, f"discovery missed {sorted(expected - names)}"
    on_disk = _on_disk(LAB_ROOT, "acesel_lab")
    assert on_disk <= names, f"not imported: {sorted(on_disk - names)}"


def test_checker_detects_a_module_that_imports_rclpy(tmp_path):
    pkg = tmp_path / "fakelayer"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "a_clean.py").write_text("import json\n")
    (pkg / "b_ros.py").write_text("import rclpy\n")
    (pkg / "c_broken.py").write_text("raise ImportError('boom')\n")
    rows = _check(["fakelayer"], extra_path=tmp_path)
    assert [(n, loaded) for n, loaded, _ in rows] == [
        ("fakelayer", False), ("fakelayer.a_clean", False), ("fakelayer.b_ros", True),
        ("fakelayer.c_broken", None)]
    assert "boom" in rows[-1][2]


def test_checker_names_the_lab_module_a_product_module_loads(tmp_path):
    pkg = tmp_path / "fakeproduct"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "a_clean.py").write_text("import json\n")
    (pkg / "b_lab.py").write_text("import acesel_lab.scenes.render\n")
    rows = _check(["fakeproduct"], extra_path=tmp_path, watch=LAB_ONLY)
    assert [(n, loaded) for n, loaded, _ in rows] == [
        ("fakeproduct", False), ("fakeproduct.a_clean", False), ("fakeproduct.b_lab", True)]
    assert rows[-1][2] == "acesel_lab"


# Each layer, imported alone, loads only itself and the layers below it.
BELOW = {"acesel_ros.core": {"core"}, "acesel_ros.io": {"core", "io"},
         "acesel_ros.data": {"core", "io", "data"},
         "acesel_ros.site": {"core", "io", "data", "site"},
         "acesel_ros.cli": {"core", "io", "data", "site", "cli"}}
LOADED = r"""
import importlib, json, pkgutil, sys
root = sys.argv[1]
pkg = importlib.import_module(root)
for info in pkgutil.walk_packages(pkg.__path__, root + "."):
    importlib.import_module(info.name)
print(json.dumps(sorted({m.split(".")[1] for m in sys.modules
                         if m.startswith("acesel_ros.") and m.count(".") >= 1})))
"""


def test_layers_only_look_down():
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")])
    for root, allowed in BELOW.items():
        proc = subprocess.run([sys.executable, "-c", LOADED, root], capture_output=True,
                              text=True, timeout=300, env=env, cwd=ROOT)
        assert proc.returncode == 0, proc.stderr[-4000:]
        loaded = set(json.loads(proc.stdout.strip().splitlines()[-1]))
        assert loaded <= allowed, f"{root} imports {sorted(loaded - allowed)} (a layer above it)"


def _imported_modules(path: Path, package: str) -> set[str]:
    """The dotted names every import statement of the module at `path` (in `package`) names,
    those under `if TYPE_CHECKING:` included."""
    import ast

    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = package.rsplit(".", node.level - 1)[0] if node.level else ""
            module = ".".join(p for p in (base, node.module) if p)
            names |= {module} | {f"{module}.{a.name}" for a in node.names}
    return names


def test_the_node_process_never_imports_the_node():
    """ros/process.py gets the node class from its caller (ros/localizer_node.py passes itself):
    it imports nothing of the node's module, not even for type checking."""
    ros = ROOT / "acesel_ros" / "ros"
    process = _imported_modules(ros / "process.py", "acesel_ros.ros")
    assert "acesel_ros.ros.node_config" in process  # the parser sees relative imports
    assert not {n for n in process if n.startswith("acesel_ros.ros.localizer_node")}, process
    assert "acesel_ros.ros.process" in _imported_modules(ros / "localizer_node.py",
                                                         "acesel_ros.ros")
