"""Import a file of scripts/ as a module, for the tests of the diagnostic scripts."""
from __future__ import annotations

import importlib.util
from pathlib import Path

SCRIPTS = Path(__file__).resolve().parents[1] / "scripts"


def load_script(name: str):
    """The module scripts/<name>.py, executed fresh."""
    spec = importlib.util.spec_from_file_location(name, SCRIPTS / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def identical_views_scene():
    """A tiny `lighting_occluders` room whose 3 queries sit exactly at mapping poses, under the
    mapping lighting and without occluders: every query cell is also a mapping cell."""
    from dataclasses import replace

    from acesel_ros.data.scenes import build_family

    scene = build_family("lighting_occluders", seed=3, n_train=4, n_test=3, height=96)
    return replace(scene, test=scene.train[:3], test_lights=None, test_occluders=None)
