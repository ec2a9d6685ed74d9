"""Generated scenes shared by the tests of the lab's diagnostics."""
from __future__ import annotations


def identical_views_scene():
    """A tiny `lighting_occluders` room whose 3 queries sit exactly at mapping poses, under the
    mapping lighting and without occluders: every query cell is also a mapping cell."""
    from dataclasses import replace

    from acesel_lab.scenes.families import build_family

    scene = build_family("lighting_occluders", seed=3, n_train=4, n_test=3, height=96)
    return replace(scene, test=scene.train[:3], test_lights=None, test_occluders=None)
