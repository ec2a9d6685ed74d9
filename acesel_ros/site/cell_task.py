"""One cell's mapping, as a Ray task runs it (or the caller's process with no workers).

Frames are not picklable (their images load through closures), so a task gets the input's
path and reader options and the names of its cell's frames, reads the input again itself
through the reader registry and trains an ordinary map of those frames (`core.trainer`),
written atomically: a task that dies leaves at most a temporary beside the map, which the next
attempt (and the end of the run) removes. It then pools the encoder features of the frames it
owns (`pool`, the cell's core frames) for the site's retrieval, beside the map
(site/pooled.py), so that no frame is encoded again in the driver.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

from ..core.config import MappingConfig
from ..core.errors import InputError
from ..core.frames import Frame
from ..data.reader_protocol import ReadOptions
from ..data.registry import read_frames
from .pooled import pooled_path, write_pooled


@dataclass(frozen=True)
class InputSpec:
    """What reads the input again in another process: its path and reader options (no
    callbacks, no progress bars)."""
    path: str
    options: ReadOptions = ReadOptions()

    def read(self) -> list[Frame]:
        return read_frames(self.path, self.options)


@dataclass(frozen=True)
class CellTask:
    """One cell to map: its name and frames, the map to write, how to read the input, the
    mapping configuration, the encoder, the torch threads to use (0: leave them) and the frames
    (of `frames`) whose pooled vectors it writes for the retrieval (none: no file)."""
    name: str
    frames: tuple[str, ...]
    map_path: str
    input: InputSpec
    config: MappingConfig
    encoder_path: Optional[str] = None
    threads: int = 0
    pool: tuple[str, ...] = ()


@dataclass(frozen=True)
class CellResult:
    name: str
    time_s: float  # the whole task: reading, mapping, pooling
    summary: dict  # core.trainer.train_map's
    pool_s: float = 0.0  # of time_s, pooling the retrieval vectors


def temporaries(map_path) -> list[Path]:
    """Temporaries an interrupted atomic write of `map_path`, or of its pooled vectors, may have
    left (core/atomic.py)."""
    out = []
    for p in (Path(map_path), pooled_path(map_path)):
        out += sorted(p.parent.glob(f".{p.name}.*")) if p.parent.is_dir() else []
    return out


def select_frames(frames: list[Frame], names: tuple[str, ...], cell: str) -> list[Frame]:
    """The frames named `names`, in that order; InputError naming the first one missing."""
    by_name = {f.name: f for f in frames}
    missing = [n for n in names if n not in by_name]
    if missing:
        raise InputError(f"cell {cell}: frame {missing[0]!r} is no longer in the input")
    return [by_name[n] for n in names]


def run_cell(task: CellTask) -> CellResult:
    """Map one cell; raises on failure (the caller retries and records the error)."""
    from ..core import trainer

    t0 = time.perf_counter()
    if task.threads > 0:
        import torch

        torch.set_num_threads(task.threads)
    for tmp in temporaries(task.map_path):  # a previous attempt's, killed mid-write
        tmp.unlink(missing_ok=True)
    frames = select_frames(task.input.read(), task.frames, task.name)
    pooled_path(task.map_path).unlink(missing_ok=True)  # a previous run's, of other frames
    summary = trainer.train_map(frames, task.map_path, task.config, progress=False,
                                encoder_path=task.encoder_path)
    t1 = time.perf_counter()
    if task.pool:
        write_cell_pooled(task, select_frames(frames, task.pool, task.name))
    t2 = time.perf_counter()
    return CellResult(task.name, round(t2 - t0, 1), summary, round(t2 - t1, 1))


def write_cell_pooled(task: CellTask, frames: list[Frame]) -> None:
    """The pooled retrieval vectors of `frames`, beside the task's map."""
    from ..core.encoder import load_encoder, resolve_device
    from .describe import GEM_P, pool_frames

    dev = resolve_device(task.config.device)
    encoder, sha = load_encoder(task.encoder_path, dev)
    vectors = pool_frames(frames, encoder, dev, task.config.image_height)
    write_pooled(pooled_path(task.map_path), [f.name for f in frames], vectors, sha,
                 task.config.image_height, GEM_P)
