"""What a wall-clock budget reached, as a fixed schedule of the same size.

A map made under a budget (`minutes` > 0) trains as long as the machine allows, so the same
input and seed give another map on another day or machine. The map's summary records what the
budget reached (buffer filled, head iterations, memory rows, torch threads); `fixed_schedule`
turns that into the `--set` fields of a fixed schedule of the same size, which gives the same
map again for the same input, seed and thread count (docs/reference.md, "Reproducible maps").
"""
from __future__ import annotations

import math

from .config import MappingConfig


def fixed_schedule(summary: dict, config: MappingConfig) -> dict:
    """The fields (minutes, buffer_size, max_iterations, epochs) of a fixed schedule as long as
    the one `summary` (train_map's) reached: no budget, the buffer it filled, the most head
    iterations one head trained, and enough passes that `epochs` does not cap them."""
    buffer = max(1, int(summary["buffer"]))
    iterations = max(1, max(int(h["iterations"]) for h in summary["heads"]))
    smallest = max(1, min(int(h["buffer"]) for h in summary["heads"]))
    passes = iterations * min(config.batch_size, smallest) / smallest
    return {"minutes": 0, "buffer_size": buffer, "max_iterations": iterations,
            "epochs": math.ceil(passes * 100 + 1) / 100}


def fixed_schedule_flags(fields: dict) -> str:
    """`--minutes 0 --set buffer_size=B ...` for acesel-map."""
    sets = " ".join(f"--set {k}={v:g}" if isinstance(v, float) else f"--set {k}={v}"
                    for k, v in fields.items() if k != "minutes")
    return f"--minutes 0 {sets}"
