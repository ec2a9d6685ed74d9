"""The tiny mapping schedule of the test suite and the quick lab diagnostics (not a user
preset): seconds per map, enough for plumbing checks and coarse accuracy, far too little for
real scenes."""
from __future__ import annotations

from acesel_ros.core.config import MappingConfig, preset

TINY = dict(image_height=240, buffer_size=120_000, samples_per_image=1024, batch_size=2048,
            epochs=100.0, max_iterations=1500, head_width=256, attention_iterations=30,
            attention_images=2)

# the same schedule as acesel-map flags (later --set flags override these)
TINY_FLAGS = ["--preset", "cpu"] + [a for k, v in TINY.items() for a in ("--set", f"{k}={v}")]


def tiny_preset(**overrides) -> MappingConfig:
    """`cpu` with the tiny schedule and `overrides` on top."""
    return preset("cpu", **{**TINY, **overrides})
