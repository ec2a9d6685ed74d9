"""Mapping configuration as small dataclasses, and the presets, all in one place.

Presets, each a point on the mapping-time / accuracy curve (docs/benchmarks.md):
- `auto` (DEFAULT_PRESET, what `acesel-map` uses): `budget` where the input has depth, `cpu_wide`
  where it has none (`auto_preset`). With depth, `budget` mapped an 80-frame room in 24 % of
  `cpu_wide`'s time and beat it on all four generated scene families (on a 100 m street 100 %
  of queries within 5 cm against none localized); without depth it is 4-5x faster
  than `cpu_wide` but behind on the forward-facing fern (17 % against 67 % within 2 % of the
  camera spread over three folds), so an RGB-only input keeps `cpu_wide`'s schedule
  (docs/benchmarks.md, "Side by side", "fern over five folds", "The default: `auto`").
- `budget`: maps within a wall-clock budget (`minutes`, 5.5) instead of a fixed schedule: 45 %
  of the time left after the attention warm-up fills the buffer, the rest trains a 256-wide
  head on whitened features with batch 2048 for as many iterations as fit in the rest
  (docs/method.md, "Head training under a time budget"), and the map keeps a scene memory of
  50 000 buffer rows (docs/method.md, "Scene memory"). On the real RGB-only fox capture it is
  ahead of `cpu_wide` within 1 % of the camera spread and level within 2 %, on fern behind; its
  queries take about 30-190 ms longer.
- `cpu_wide`: the best map from a fixed schedule on a CPU: a 1.2 M-feature buffer and 2700
  iterations of the paper's 512-wide head (a 3.2 MB map).
- `cpu` (QUICK_PRESET, what the demo and the quick benchmarks use): the 256-wide head on a third
  of the buffer for a third of the iterations; maps a ~150-image scene in about 5 minutes.
- `paper`: ACE's published setting (8 M buffer, 16 epochs of batch 5120), for a GPU.

Two limits size the head's schedule, with different roles: `max_iterations` is the schedule
itself (the CPU presets train a fixed count), and `epochs` caps the passes over the buffer
actually filled, so a small scene's buffer is not trained on for ever; with `max_iterations` 0
the schedule is `epochs` passes (the paper's and the budget's way).
Values are checked here; a bad one raises `ConfigError` naming its field.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields, replace

from .errors import ConfigError

STRATEGIES = ("random", "attention", "edge", "attention_edge")


@dataclass
class SamplingConfig:
    strategy: str = "attention_edge"
    sigma: float = 0.3  # keep the top sigma of feature cells by attention score
    gamma_px: float = 7.0  # widen the attention ∩ edge mask by this radius (pixels)
    canny_low: float = 50.0
    canny_high: float = 150.0
    # share of each image's buffer samples drawn uniformly from the valid cells the strategy
    # leaves out (0 = the strategy alone, the paper's setting); see docs/method.md
    random_share: float = 0.0


@dataclass
class LossConfig:
    tau_max: float = 50.0  # soft clamp tau(t) = sqrt(1 - t^2) * tau_max + tau_min (px)
    tau_min: float = 1.0
    hard_clamp_px: float = 1000.0
    depth_min: float = 0.1
    depth_max: float = 1000.0
    invalid_depth: float = 10.0  # invalid predictions are pulled to this depth on the ray
    depth_weight: float = 10.0  # weight of the 3-D loss (metres) where depth is known


@dataclass
class MappingConfig:
    image_height: int = 480
    buffer_size: int = 8_000_000
    samples_per_image: int = 1024
    batch_size: int = 5120
    epochs: float = 16.0
    max_iterations: int = 0  # 0 = as many as epochs * buffer / batch
    lr_min: float = 5e-4
    lr_max: float = 5e-3
    aug_scale: tuple[float, float] = (2 / 3, 3 / 2)
    aug_rotation_deg: float = 15.0
    head_width: int = 512
    head_blocks: int = 1
    # train the head on PCA-whitened features projected to this many dimensions, folded back
    # into the first layer afterwards (0 = raw features); see core/whitening.py
    whiten_dims: int = 0
    use_depth: bool = True  # add the 3-D loss when the input carries depth
    attention_iterations: int = 200  # joint warm-up of attention + a throw-away head
    attention_images: int = 2  # whole feature maps per warm-up step
    attention_entropy: float = 0.05
    # wall-clock budget of the whole mapping run (0 = none: the buffer and iterations above).
    # With one, the buffer fills for `fill_share` of the time left after the attention warm-up
    # (at most `buffer_size`), and the head trains for what then remains, as many iterations as
    # fit on this machine (at most `epochs` passes over the buffer)
    minutes: float = 0.0
    fill_share: float = 0.3
    # and it stops earlier once the head could no longer pass over the buffer this many times
    min_epochs: float = 12.0
    heads: int = 1
    # a scene memory (core/scene_memory.py) of this many buffer rows kept with their scene
    # coordinates, searched at localization as one more head (0 = none); keys of memory_dims
    memory_rows: int = 0
    memory_dims: int = 64
    seed: int = 0
    device: str = "auto"
    sampling: SamplingConfig = field(default_factory=SamplingConfig)
    loss: LossConfig = field(default_factory=LossConfig)

    def to_dict(self) -> dict:
        return asdict(self)


_CPU = dict(image_height=360, buffer_size=400_000, samples_per_image=1024, batch_size=5120,
            epochs=20.0, max_iterations=900, head_width=256, attention_iterations=100)
PRESETS = {
    "paper": {},
    "cpu": _CPU,
    "cpu_wide": {**_CPU, "buffer_size": 1_200_000, "max_iterations": 2700, "head_width": 512},
    # a wall-clock budget instead of a schedule: buffer and head iterations sized to this machine
    "budget": {**_CPU, "minutes": 5.5, "fill_share": 0.45, "buffer_size": 2_000_000, "max_iterations": 0,
               "epochs": 50.0, "batch_size": 2048,
               "whiten_dims": 128, "memory_rows": 50_000, "memory_dims": 32},
}


AUTO_PRESET = "auto"  # not a table of its own: the preset below for the input at hand
AUTO_CHOICE = {True: "budget", False: "cpu_wide"}  # input with depth -> preset
DEFAULT_PRESET = AUTO_PRESET  # acesel-map without --preset
QUICK_PRESET = "cpu"  # the demo and the quick benchmark comparisons
PRESET_NAMES = (AUTO_PRESET, *PRESETS)  # what --preset accepts


def auto_preset(with_depth: bool) -> str:
    """The preset `auto` stands for: `budget` for an input with depth, `cpu_wide` for one without."""
    return AUTO_CHOICE[bool(with_depth)]


def resolve_preset(name: str, with_depth: bool) -> str:
    """`name`, or for `auto` the preset it stands for on an input with or without depth."""
    return auto_preset(with_depth) if name == AUTO_PRESET else name


def preset(name: str, **overrides) -> MappingConfig:
    """The preset `name` with overrides; `sampling=`/`loss=` take dicts or dataclasses.
    Raises ConfigError naming the field of any unknown or out-of-range value."""
    if name == AUTO_PRESET:
        raise ConfigError("preset", f"{AUTO_PRESET!r} stands for a preset chosen from the input "
                                    "(resolve_preset), not a table of its own")
    if name not in PRESETS:
        raise ConfigError("preset", f"unknown preset {name!r} (choose from {', '.join(PRESET_NAMES)})")
    values = {**PRESETS[name], **overrides}
    cfg = MappingConfig()
    known = {f.name for f in fields(MappingConfig)}
    for key in values:
        if key not in known:
            raise ConfigError(key, "unknown configuration field")
    for sub, cls in (("sampling", SamplingConfig), ("loss", LossConfig)):
        if isinstance(values.get(sub), dict):
            unknown = set(values[sub]) - {f.name for f in fields(cls)}
            if unknown:
                raise ConfigError(f"{sub}.{sorted(unknown)[0]}", "unknown configuration field")
            values[sub] = replace(getattr(cfg, sub), **values[sub])
    cfg = replace(cfg, **values)
    if cfg.sampling.strategy not in STRATEGIES:
        raise ConfigError("sampling.strategy", f"unknown strategy {cfg.sampling.strategy!r} "
                          f"(choose from {', '.join(STRATEGIES)})")
    if not 0.0 <= cfg.sampling.random_share < 1.0:
        raise ConfigError("sampling.random_share", f"must lie in [0, 1), got {cfg.sampling.random_share}")
    if cfg.minutes < 0:
        raise ConfigError("minutes", f"must be at least 0 (0 = no time budget), got {cfg.minutes}")
    if not 0.0 < cfg.fill_share < 1.0:
        raise ConfigError("fill_share", f"must lie in (0, 1), got {cfg.fill_share}")
    if cfg.min_epochs <= 0:
        raise ConfigError("min_epochs", f"must be above 0, got {cfg.min_epochs}")
    if cfg.whiten_dims < 0:
        raise ConfigError("whiten_dims", f"must be at least 0 (0 = off), got {cfg.whiten_dims}")
    if cfg.memory_rows < 0:
        raise ConfigError("memory_rows", f"must be at least 0 (0 = no memory), got {cfg.memory_rows}")
    if not 1 <= cfg.memory_dims <= 512:
        raise ConfigError("memory_dims", f"must lie in [1, 512], got {cfg.memory_dims}")
    if cfg.heads < 1:
        raise ConfigError("heads", f"must be at least 1, got {cfg.heads}")
    return cfg
