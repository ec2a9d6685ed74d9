"""Named mapping configurations of the lab: the product's presets (`acesel_ros.core.config`) and
the fixed CPU schedule the older experiments and benchmarks compare against.

`cpu_long` (`cpu` with 3x the buffer, 1.2 M features, and 3x the iterations, 2700) was a preset
of `acesel-map` until `auto` became its default: `cpu_wide`, the same schedule with the paper's
512-wide head, is more accurate, and `budget` is faster and, with depth, more accurate too
(docs/experiments.md, "Fixed schedules: buffer, iterations and head width"; docs/benchmarks.md,
"The default: `budget` on every input"). It stays here as the reference schedule of the lab's
caches and curves.
"""
from __future__ import annotations

from acesel_ros.core.config import MappingConfig
from acesel_ros.core.config import preset as product_preset

LAB_PRESETS = {"cpu_long": {"buffer_size": 1_200_000, "max_iterations": 2700}}  # on top of `cpu`


def preset(name: str, **overrides) -> MappingConfig:
    """The product's preset `name`, or the lab's (on top of `cpu`), with overrides."""
    if name in LAB_PRESETS:
        return product_preset("cpu", **{**LAB_PRESETS[name], **overrides})
    return product_preset(name, **overrides)
