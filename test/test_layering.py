"""Layering: core/, io/, data/ and cli/ import without rclpy (only acesel_ros.ros may use it).

Modules are discovered with pkgutil, so new ones are covered; a module that fails to import
fails the test (nothing is skipped)."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LAYERS = ["acesel_ros.core", "acesel_ros.io", "acesel_ros.data", "acesel_ros.cli"]

# Imports every module under each root in turn; after each import records whether rclpy is loaded.
CHECKER = r"""
import importlib, json, pkgutil, sys, traceback
rows = []
for root in sys.argv[1:]:
    try:
        pkg = importlib.import_module(root)
    except Exception:
        rows.append([root, None, traceback.format_exc(limit=3)]); continue
    rows.append([root, "rclpy" in sys.modules, ""])
    errors = []
    found = pkgutil.walk_packages(pkg.__path__, root + ".", onerror=errors.append)
    for info in sorted(found, key=lambda m: m.name):
        try:
            importlib.import_module(info.name)
            rows.append([info.name, "rclpy" in sys.modules, ""])
        except Exception:
            rows.append([info.name, None, traceback.format_exc(limit=3)])
    rows.extend([name, None, "walk_packages could not import it"] for name in errors)
print(json.dumps(rows))
"""


def _check(roots, extra_path=None):
    env = dict(os.environ)
    paths = [str(ROOT)] + ([str(extra_path)] if extra_path else [])
    env["PYTHONPATH"] = os.pathsep.join(paths + [env.get("PYTHONPATH", "")])
    proc = subprocess.run([sys.executable, "-c", CHECKER, *roots], capture_output=True,
                          text=True, timeout=300, env=env, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-4000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


def test_engine_io_data_and_cli_never_import_rclpy():
    rows = _check(LAYERS)
    broken = {name: err for name, loaded, err in rows if loaded is None}
    assert not broken, "modules failed to import:\n" + "\n".join(f"{k}: {v}" for k, v in broken.items())
    first = next((name for name, loaded, _ in rows if loaded), None)
    assert first is None, f"importing {first} pulled in rclpy (only acesel_ros.ros may use it)"
    names = {name for name, _, _ in rows}
    expected = {"acesel_ros.core.errors", "acesel_ros.core.geometry", "acesel_ros.core.frames",
                "acesel_ros.cli.map", "acesel_ros.cli.localize", "acesel_ros.cli.evaluate",
                "acesel_ros.cli.pretrain", "acesel_ros.cli.bench", "acesel_ros.cli.export",
                "acesel_ros.io.image", "acesel_ros.io.camera_info", "acesel_ros.data.bag.reader"}
    assert expected <= names, f"discovery missed {sorted(expected - names)}"
    # every .py file under the layers was imported (guards against a discovery that finds nothing)
    on_disk = {".".join(p.relative_to(ROOT).with_suffix("").parts).removesuffix(".__init__")
               for layer in LAYERS
               for p in (ROOT / layer.replace(".", "/")).rglob("*.py")}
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


# Each layer, imported alone, loads only itself and the layers below it.
BELOW = {"acesel_ros.core": {"core"}, "acesel_ros.io": {"core", "io"},
         "acesel_ros.data": {"core", "io", "data"}, "acesel_ros.cli": {"core", "io", "data", "cli"}}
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
