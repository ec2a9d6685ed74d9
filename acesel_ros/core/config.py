"""Mapping configuration as small dataclasses, and the presets, all in one place.

Presets, by purpose (how they compare in time and accuracy: docs/benchmarks.md, "The default:
`budget` on every input"):
- `auto` (DEFAULT_PRESET, what `acesel-map` uses): a name for `budget` (`resolve_preset`), the
  one default for inputs with and without depth.
- `budget`: maps within a wall-clock budget (`minutes`) instead of a fixed schedule: a share
  of the time left after the attention warm-up fills the buffer, and the rest trains a head on
  whitened features for as many iterations as fit on this machine (docs/method.md, "Head
  training under a time budget"); the map keeps a scene memory (docs/method.md, "Scene memory");
  an input without depth gets depth recovered from its poses (docs/method.md, "Depth").
- `cpu_wide`: the most accurate fixed schedule on a CPU: the paper's 512-wide head on a large
  buffer.
- `cpu` (QUICK_PRESET, what the demo and the quick benchmarks use): a quicker fixed schedule,
  a 256-wide head on a smaller buffer for fewer iterations.
- `paper`: ACE's published setting, for a GPU.

Two limits size the head's schedule, with different roles: `max_iterations` is the schedule
itself (the CPU presets train a fixed count), and `epochs` caps the passes over the buffer
actually filled, so a small scene's buffer is not trained on for ever; with `max_iterations` 0
the schedule is `epochs` passes (the paper's and the budget's way).

Each field's meaning is the string below it. Values are checked here (`BOUNDS`); a bad one
raises `ConfigError` naming its field.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields, replace
from typing import Optional

from .errors import ConfigError

STRATEGIES = ("random", "attention", "edge", "attention_edge")
MEMORY_SELECTIONS = ("random", "coverage", "frames", "distinct", "attention", "attention_edge")
ATTENTION_SELECTIONS = ("attention", "attention_edge")  # the buffer records its rows' attention


@dataclass
class SamplingConfig:
    strategy: str = "attention_edge"
    """which cells of an image enter the buffer: one of STRATEGIES (attention_edge: the paper's)"""
    sigma: float = 0.3
    """share of an image's feature cells kept by attention score (the top sigma)"""
    gamma_px: float = 7.0
    """radius (pixels) by which the attention ∩ edge mask is widened"""
    canny_low: float = 50.0
    """lower hysteresis threshold of the Canny edges"""
    canny_high: float = 150.0
    """upper hysteresis threshold of the Canny edges"""
    random_share: float = 0.0
    """share of each image's buffer samples drawn uniformly from the valid cells the strategy
    leaves out (0 = the strategy alone, the paper's setting); see docs/method.md"""


@dataclass
class LossConfig:
    tau_max: float = 50.0
    """soft clamp tau(t) = sqrt(1 - t^2) * tau_max + tau_min (pixels): its start above tau_min"""
    tau_min: float = 1.0
    """the soft clamp at the end of training (pixels)"""
    hard_clamp_px: float = 1000.0
    """a prediction reprojecting further than this (pixels) is invalid"""
    depth_min: float = 0.1
    """a prediction nearer to the camera than this (metres) is invalid"""
    depth_max: float = 1000.0
    """a prediction further from the camera than this (metres) is invalid"""
    invalid_depth: float = 10.0
    """an invalid prediction is pulled to this depth on its pixel's ray (metres)"""
    depth_weight: float = 10.0
    """weight of the 3-D loss (metres) where depth is known"""


@dataclass
class PoseDepthConfig:
    enabled: bool = False
    """recover depth for mapping frames that have none from their known poses, by a plane
    sweep of the encoder's features (core/pose_depth.py); it then serves the 3-D loss and the
    scene memory as a depth camera's does"""
    neighbours: int = 5
    """mapping frames (nearest by camera centre, optical axes within 60 degrees) each frame is
    swept against"""
    planes: int = 64
    """depth hypotheses, uniform in inverse depth"""
    dims: int = 32
    """dimensions the features are projected onto (PCA over the mapping frames) before the sweep"""
    max_disparity: float = 0.75
    """the nearest plane moves this share of the image width across the median neighbour
    baseline (sets the sweep's range from the poses, in any unit)"""
    agree: int = 2
    """neighbours whose own sweep must agree with a cell's depth for it to be kept"""
    rel_tol: float = 0.05
    """relative depth difference within which two frames' depths agree"""


@dataclass
class MappingConfig:
    image_height: int = 480
    """height (pixels) the images are resized to, for mapping and, by default, for queries"""
    buffer_size: int = 8_000_000
    """most features the buffer holds"""
    samples_per_image: int = 1024
    """most features sampled from an image on each pass over the images"""
    batch_size: int = 5120
    """features per head training iteration"""
    epochs: float = 16.0
    """most passes over the buffer the head's schedule spans"""
    max_iterations: int = 0
    """head training iterations (0 = as many as epochs * buffer / batch)"""
    lr_min: float = 5e-4
    """learning rate at the start and end of the one-cycle schedule"""
    lr_max: float = 5e-3
    """learning rate at the one-cycle schedule's peak"""
    aug_scale: tuple[float, float] = (2 / 3, 3 / 2)
    """range of the random scale of each buffer image (augmentation)"""
    aug_rotation_deg: float = 15.0
    """largest random in-plane rotation of each buffer image (degrees)"""
    head_width: int = 512
    """width of the regression head's layers"""
    head_blocks: int = 1
    """residual blocks of the regression head"""
    whiten_dims: int = 0
    """train the head on PCA-whitened features projected to this many dimensions, folded back
    into its first layer afterwards (0 = raw features); see core/whitening.py"""
    use_depth: bool = True
    """use the input's depth where it carries one (for the 3-D loss and the scene memory);
    off, the input is mapped as RGB-only (`--no-depth`)"""
    attention_iterations: int = 200
    """iterations of the joint warm-up of the attention network and a throw-away head"""
    attention_images: int = 2
    """whole feature maps per warm-up iteration"""
    attention_entropy: float = 0.05
    """weight of the attention's entropy in the warm-up loss"""
    minutes: float = 0.0
    """wall-clock budget of the whole run, in minutes (0 = none: the buffer and iterations
    above); with one, the head trains for what the fill leaves, as many iterations as fit on
    this machine (at most `epochs` passes over the buffer)"""
    fill_share: float = 0.3
    """under a budget, the share of the time left after the attention warm-up that the buffer
    fills for (at most `buffer_size`)"""
    min_epochs: float = 12.0
    """under a budget, the fill stops earlier once the head could no longer pass over the
    buffer this many times in the time left"""
    heads: int = 1
    """heads of the map, one per k-means region of the camera positions"""
    memory_rows: int = 0
    """buffer rows kept with their scene coordinates as a scene memory (core/scene_memory.py),
    searched at localization as one more head (0 = none)"""
    memory_dims: int = 64
    """dimensions of the scene memory's keys"""
    memory_selection: str = "random"
    """which buffer rows the scene memory keeps: random, coverage (spread over the scene's known
    points), frames (an equal share per mapping frame), distinct (few near neighbours),
    attention (the highest attention rank in their image) or attention_edge (the paper's
    attention ∩ edge cells first); core/memory_rows.py"""
    seed: int = 0
    """seed of every random draw of the run"""
    device: str = "auto"
    """where to train: auto, cpu or cuda"""
    sampling: SamplingConfig = field(default_factory=SamplingConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    pose_depth: PoseDepthConfig = field(default_factory=PoseDepthConfig)

    def to_dict(self) -> dict:
        return asdict(self)

    def needs_attention(self) -> bool:
        """Whether mapping trains the attention network: its sampling ranks cells by it, or its
        memory selection asks for the buffer rows' attention."""
        return "attention" in self.sampling.strategy or self.memory_selection in ATTENTION_SELECTIONS


_CPU = dict(image_height=360, buffer_size=400_000, samples_per_image=1024, batch_size=5120,
            epochs=20.0, max_iterations=900, head_width=256, attention_iterations=100)
PRESETS = {
    "paper": {},
    "cpu": _CPU,
    "cpu_wide": {**_CPU, "buffer_size": 1_200_000, "max_iterations": 2700, "head_width": 512},
    # a wall-clock budget instead of a schedule: buffer and head iterations sized to this machine
    "budget": {**_CPU, "minutes": 5.5, "fill_share": 0.45, "buffer_size": 2_000_000, "max_iterations": 0,
               "epochs": 50.0, "batch_size": 2048,
               "whiten_dims": 128, "memory_rows": 50_000, "memory_dims": 32,
               # half of each image's cells by the paper's selection, half at random, and the
               # memory an equal share per frame (docs/benchmarks.md, "Sampling ablation")
               "sampling": {"random_share": 0.5}, "memory_selection": "frames",
               "pose_depth": {"enabled": True}},
}


AUTO_PRESET = "auto"  # not a table of its own: a name for AUTO_CHOICE
AUTO_CHOICE = "budget"  # what `auto` maps with, on every input
DEFAULT_PRESET = AUTO_PRESET  # acesel-map without --preset
QUICK_PRESET = "cpu"  # the demo and the quick benchmark comparisons
PRESET_NAMES = (AUTO_PRESET, *PRESETS)  # what --preset accepts


def resolve_preset(name: str) -> str:
    """`name`, or for `auto` the preset it stands for (AUTO_CHOICE)."""
    return AUTO_CHOICE if name == AUTO_PRESET else name


@dataclass(frozen=True)
class Bound:
    """A field's valid range: above `lo` and below `hi` (None: no such limit), each end included
    unless open; `zero` says what 0 means where 0 turns the field's feature off."""
    lo: Optional[float] = None
    hi: Optional[float] = None
    lo_open: bool = False
    hi_open: bool = False
    zero: str = ""

    def holds(self, v) -> bool:
        return ((self.lo is None or (v > self.lo if self.lo_open else v >= self.lo))
                and (self.hi is None or (v < self.hi if self.hi_open else v <= self.hi)))

    def text(self) -> str:
        """The range in words: "lie in (0, 1)", "be at least 0 (0 = off)", "be above 0"."""
        if self.hi is not None:
            words = f"lie in {'(' if self.lo_open else '['}{self.lo}, {self.hi}{')' if self.hi_open else ']'}"
        else:
            words = f"be above {self.lo}" if self.lo_open else f"be at least {self.lo}"
        return words + (f" ({self.zero})" if self.zero else "")


# the sizes a map file may record (core/mapcheck.py refuses a map with others): inclusive bounds
IMAGE_HEIGHT = (32, 4096)
HEAD_WIDTH = (8, 4096)
HEAD_BLOCKS = (0, 16)
NUM_HEADS = (1, 64)
MEMORY_ROWS = (0, 10_000_000)  # 0 = no scene memory

BOUNDS = {  # the checked fields, in the order `preset` checks them
    "sampling.random_share": Bound(0, 1, hi_open=True),
    "minutes": Bound(0, zero="0 = no time budget"),
    "fill_share": Bound(0, 1, lo_open=True, hi_open=True),
    "min_epochs": Bound(0, lo_open=True),
    "whiten_dims": Bound(0, 512, zero="0 = off"),  # at most the encoder's 512 channels
    "memory_rows": Bound(*MEMORY_ROWS, zero="0 = no memory"),
    "memory_dims": Bound(1, 512),
    "heads": Bound(*NUM_HEADS),
    "image_height": Bound(*IMAGE_HEIGHT),  # a run refused here would write a map no loader takes
    "head_width": Bound(*HEAD_WIDTH),
    "head_blocks": Bound(*HEAD_BLOCKS),
    "pose_depth.neighbours": Bound(2, 64),
    "pose_depth.planes": Bound(8, 512),
    "pose_depth.dims": Bound(4, 512),
    "pose_depth.max_disparity": Bound(0, 4, lo_open=True),
    "pose_depth.agree": Bound(1, 64),
    "pose_depth.rel_tol": Bound(0, 1, lo_open=True, hi_open=True),
}


SUBCONFIGS = {"sampling": SamplingConfig, "loss": LossConfig, "pose_depth": PoseDepthConfig}  # nested tables


def field_value(cfg: MappingConfig, name: str):
    """The value of field `name` of `cfg`; `sampling.X` / `loss.X` name nested fields."""
    value = cfg
    for part in name.split("."):
        value = getattr(value, part)
    return value


def check_choice(name: str, what: str, value, choices: tuple[str, ...]) -> None:
    """ConfigError naming field `name` unless `value` is one of `choices`."""
    if value not in choices:
        raise ConfigError(name, f"unknown {what} {value!r} (choose from {', '.join(choices)})")


def preset(name: str, **overrides) -> MappingConfig:
    """The preset `name` with overrides; `sampling=`/`loss=` take dicts or dataclasses.
    Raises ConfigError naming the field of any unknown or out-of-range value."""
    if name == AUTO_PRESET:
        raise ConfigError("preset", f"{AUTO_PRESET!r} is a name for {AUTO_CHOICE!r} "
                                    "(resolve_preset), not a table of its own")
    if name not in PRESETS:
        raise ConfigError("preset", f"unknown preset {name!r} (choose from {', '.join(PRESET_NAMES)})")
    base = PRESETS[name]
    values = {**base, **overrides}
    for sub in SUBCONFIGS:  # an override of a nested table keeps the preset's other fields in it
        if isinstance(base.get(sub), dict) and isinstance(overrides.get(sub), dict):
            values[sub] = {**base[sub], **overrides[sub]}
    cfg = MappingConfig()
    known = {f.name for f in fields(MappingConfig)}
    for key in values:
        if key not in known:
            raise ConfigError(key, "unknown configuration field")
    for sub, cls in SUBCONFIGS.items():
        if isinstance(values.get(sub), dict):
            unknown = set(values[sub]) - {f.name for f in fields(cls)}
            if unknown:
                raise ConfigError(f"{sub}.{sorted(unknown)[0]}", "unknown configuration field")
            values[sub] = replace(getattr(cfg, sub), **values[sub])
    cfg = replace(cfg, **values)
    check_choice("sampling.strategy", "strategy", cfg.sampling.strategy, STRATEGIES)
    check_choice("memory_selection", "selection", cfg.memory_selection, MEMORY_SELECTIONS)
    for key, bound in BOUNDS.items():
        value = field_value(cfg, key)
        if not bound.holds(value):
            raise ConfigError(key, f"must {bound.text()}, got {value}")
    return cfg


PARTITION_METHODS = ("grid", "kmeans")


@dataclass(frozen=True)
class PartitionConfig:
    """How a site's frames are cut into cells (site/partition.py)."""
    method: str = "grid"
    """grid: squares of cell_size on a fixed origin (a frame added or removed changes only the
    cells around it); kmeans: k-means of the positions, one cell per occupied square"""
    cell_size: float = 8.0
    """side of a cell's square, horizontally (metres)"""
    overlap: float = 1.5
    """frames within this horizontal distance of a cell's own frames join it too (metres)"""
    floor_height: float = 2.5
    """height of a floor's band along the up axis: frames in different bands never share a
    cell (metres)"""
    min_frames: int = 20
    """a cell with fewer frames of its own is merged into the nearest cell of its floor, a floor
    with fewer frames into the floor nearest in height"""
    seed: int = 0
    """seed of the k-means draws"""
    seconds_per_frame: float = 0.55
    """with a time budget (`minutes`): each cell maps for this many seconds per frame of the
    cell, at least `min_cell_seconds` and at most the preset's budget, so that a site costs
    what its frames cost (0: every cell the preset's whole budget)"""
    min_cell_seconds: float = 60.0
    """the shortest budget a cell gets (its fixed costs: encoder, attention, memory, saving)"""

    def to_dict(self) -> dict:
        return asdict(self)

    def cell_minutes(self, budget_minutes: float, frames: int) -> float:
        """A cell of `frames` frames' budget in minutes, under the preset's `budget_minutes`
        (0: no budget, a fixed schedule, kept)."""
        if budget_minutes <= 0 or self.seconds_per_frame <= 0:
            return budget_minutes
        seconds = max(self.min_cell_seconds, self.seconds_per_frame * frames)
        return round(min(60.0 * budget_minutes, seconds) / 60.0, 4)


PARTITION_BOUNDS = {
    "cell_size": Bound(0.1, 1e6),
    "overlap": Bound(0, 1e6),
    "floor_height": Bound(0.1, 1e6),
    "min_frames": Bound(2, 1_000_000),
    "seed": Bound(0, 2 ** 32 - 1),
    "seconds_per_frame": Bound(0, 1e6, zero="0 = every cell the preset's whole budget"),
    "min_cell_seconds": Bound(0, 1e6),
}


def partition_config(**values) -> PartitionConfig:
    """A PartitionConfig from keyword values (defaults for the others). Raises ConfigError
    naming the field of an unknown, mistyped or out-of-range value."""
    known = {f.name for f in fields(PartitionConfig)}
    for key in values:
        if key not in known:
            raise ConfigError(key, "unknown partition field")
    cfg = PartitionConfig(**values)
    if cfg.method not in PARTITION_METHODS:
        raise ConfigError("method", f"unknown partition method {cfg.method!r} (choose from "
                                    f"{', '.join(PARTITION_METHODS)})")
    for key, bound in PARTITION_BOUNDS.items():
        value = getattr(cfg, key)
        integral = key in ("min_frames", "seed")
        if isinstance(value, bool) or not isinstance(value, int if integral else (int, float)):
            raise ConfigError(key, f"must be {'an integer' if integral else 'a number'}, got {value!r}")
        if not bound.holds(value):  # NaN holds no bound either
            raise ConfigError(key, f"must {bound.text()}, got {value}")
    if cfg.overlap > cfg.cell_size:
        raise ConfigError("overlap", f"must be at most cell_size ({cfg.cell_size}), got {cfg.overlap}")
    return cfg
