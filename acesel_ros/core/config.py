"""Mapping configuration as small dataclasses, and the presets, all in one place.

`paper` is ACE's published setting (SPEC §6). `cpu` is sized by measurement to map a ~150-image
scene in about 5 minutes on 2 CPU cores (docs/benchmarks.md); the benchmarks and the demo use it.
`cpu_long` trains the same head on 3x the buffer for 3x the iterations: about 2.5x the mapping
time, and clearly better maps (docs/encoder.md, "mapping budget"). `cpu_wide`, the default of
`acesel-map`, is `cpu_long` with the paper's 512-wide head: about 1.45x `cpu_long`'s mapping time,
a 3.2 MB map, and better maps where the scene is textured and the queries see other lighting or
occluders (docs/benchmarks.md, "Encoder and mapping budget").
`budget` maps within a wall-clock budget (`minutes`, 5.5) instead of a fixed schedule: 45 % of
the time left after the attention warm-up fills the buffer, the rest trains a 256-wide head on
whitened features with batch 2048, its iteration count sized from the speed measured on the
machine (docs/method.md, "Head training under a time budget"). On 80-frame rooms it maps in
42-49 % of `cpu_wide`'s time, level within 10 cm / 5° and behind within 5 cm / 5°
(docs/benchmarks.md, "Map quality per minute").
`test` is a tiny setting for the test suite only.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields, replace

from .errors import InputError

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
    # photometric jitter of mapping images, as ACE's: brightness and contrast factors drawn
    # from [1 - x, 1 + x] (0 = off)
    aug_brightness: float = 0.0
    aug_contrast: float = 0.0
    # a smooth random gain field, log-gains in [-x, x] (0 = off), and a gamma in [1 - x, 1 + x]
    aug_shading: float = 0.0
    aug_gamma: float = 0.0
    head_width: int = 512
    head_blocks: int = 1
    # train the head on PCA-whitened features projected to this many dimensions, folded back
    # into the first layer afterwards (0 = raw features); see core/whitening.py
    whiten_dims: int = 0
    use_depth: bool = True  # add the 3-D loss when the input carries depth
    attention_iterations: int = 200  # joint warm-up of attention + a throw-away head
    attention_images: int = 2  # whole feature maps per warm-up step
    attention_entropy: float = 0.05
    # cells whose coordinate is unknown (no depth: sky, holes) in an image that has depth: "loss"
    # scores them by their loss like any cell; "max" scores them as the image's worst cell
    attention_unknown_depth: str = "loss"
    # wall-clock budget of the whole mapping run (0 = none: the buffer and iterations above).
    # With one, the buffer fills for `fill_share` of the time left after the attention warm-up
    # (at most `buffer_size`), and the head trains for what then remains, its iteration count
    # set from the speed measured on this machine (at most `epochs` passes over the buffer)
    minutes: float = 0.0
    fill_share: float = 0.3
    # and it stops earlier once the head could no longer pass over the buffer this many times
    min_epochs: float = 12.0
    heads: int = 1
    seed: int = 0
    device: str = "auto"
    sampling: SamplingConfig = field(default_factory=SamplingConfig)
    loss: LossConfig = field(default_factory=LossConfig)

    def to_dict(self) -> dict:
        return asdict(self)


_CPU = dict(image_height=360, buffer_size=400_000, samples_per_image=1024, batch_size=5120,
            epochs=20.0, max_iterations=900, head_width=256, attention_iterations=100)
_CPU_LONG = {**_CPU, "buffer_size": 1_200_000, "max_iterations": 2700}
PRESETS = {
    "paper": {},
    "cpu": _CPU,
    "cpu_long": _CPU_LONG,
    "cpu_wide": {**_CPU_LONG, "head_width": 512},
    # a wall-clock budget instead of a schedule: buffer and head iterations sized to this machine
    "budget": {**_CPU, "minutes": 5.5, "fill_share": 0.45, "buffer_size": 2_000_000, "max_iterations": 0,
               "epochs": 50.0, "batch_size": 2048,
               "whiten_dims": 128},
    "test": dict(image_height=240, buffer_size=120_000, samples_per_image=1024, batch_size=2048,
                 epochs=100.0, max_iterations=1500, head_width=256, attention_iterations=30,
                 attention_images=2),
}


DEFAULT_MAP_PRESET = "cpu_wide"  # what `acesel-map` uses without --preset


def preset(name: str = "cpu", **overrides) -> MappingConfig:
    """A preset with overrides; `sampling=`/`loss=` take dicts or dataclasses."""
    if name not in PRESETS:
        raise InputError(f"--preset: unknown preset {name!r} (choose from {', '.join(PRESETS)})")
    values = {**PRESETS[name], **overrides}
    cfg = MappingConfig()
    known = {f.name for f in fields(MappingConfig)}
    for key in values:
        if key not in known:
            raise InputError(f"config: unknown field {key!r}")
    for sub, cls in (("sampling", SamplingConfig), ("loss", LossConfig)):
        if isinstance(values.get(sub), dict):
            values[sub] = replace(getattr(cfg, sub), **values[sub])
    cfg = replace(cfg, **values)
    if cfg.sampling.strategy not in STRATEGIES:
        raise InputError(f"--sampling: unknown strategy {cfg.sampling.strategy!r} "
                         f"(choose from {', '.join(STRATEGIES)})")
    if not 0.0 <= cfg.sampling.random_share < 1.0:
        raise InputError(f"sampling.random_share: must lie in [0, 1), got {cfg.sampling.random_share}")
    if cfg.attention_unknown_depth not in ("loss", "max"):
        raise InputError(f"attention_unknown_depth: 'loss' or 'max', got {cfg.attention_unknown_depth!r}")
    if cfg.minutes < 0:
        raise InputError(f"minutes: must be at least 0 (0 = no time budget), got {cfg.minutes}")
    if not 0.0 < cfg.fill_share < 1.0:
        raise InputError(f"fill_share: must lie in (0, 1), got {cfg.fill_share}")
    if cfg.min_epochs <= 0:
        raise InputError(f"min_epochs: must be above 0, got {cfg.min_epochs}")
    if cfg.whiten_dims < 0:
        raise InputError(f"whiten_dims: must be at least 0 (0 = off), got {cfg.whiten_dims}")
    if cfg.heads < 1:
        raise InputError(f"--heads: must be at least 1, got {cfg.heads}")
    return cfg
