"""Named mapping configurations of the lab: the product's presets (`acesel_ros.core.config`) and
the fixed CPU schedules the experiments and benchmarks compare against.

`cpu_long` and `cpu_wide` were presets of `acesel-map` until `budget` mapped every scene family
and the real captures in about a quarter of `cpu_wide`'s time at least as accurately
(docs/benchmarks.md, "Map quality per minute"). They stay here, as the reference schedules of
the lab's caches and curves:
- `cpu_long`: `cpu` with 3x the buffer (1.2 M features) and 3x the iterations (2700);
- `cpu_wide`: `cpu_long` with the paper's 512-wide head (a 3.2 MB map).
"""
from __future__ import annotations

from acesel_ros.core.config import MappingConfig
from acesel_ros.core.config import preset as product_preset

_LONG = {"buffer_size": 1_200_000, "max_iterations": 2700}
LAB_PRESETS = {"cpu_long": _LONG, "cpu_wide": {**_LONG, "head_width": 512}}  # on top of `cpu`


def preset(name: str, **overrides) -> MappingConfig:
    """The product's preset `name`, or the lab's (on top of `cpu`), with overrides."""
    if name in LAB_PRESETS:
        return product_preset("cpu", **{**LAB_PRESETS[name], **overrides})
    return product_preset(name, **overrides)
