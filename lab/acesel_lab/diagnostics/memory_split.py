"""A map's accuracy with and without its scene memory, on one scene's test split.

    python -m acesel_lab.diagnostics.memory_split --map MAP --scene SCENE [--metric]
    python -m acesel_lab.diagnostics.memory_split --map MAP --scene SCENE --add 50000 --dims 32 \
        [--cache runs/head_cache] [--base cpu_wide]

The first form scores MAP as it is and a copy without its memory tensors (the same heads, so
the difference is the memory's alone). The second gives a map made without a memory one: the
product's `memory_build.scene_memory` over the scene's buffer as `head_recipes` caches it (--base's
buffer settings, seed 0), labelled as the product labels it (depth, else triangulation, else
the map's own head), and scores the map with and without it. The map with the memory is written beside MAP as
MAP_STEM_memory.acesel. Generated scenes are in metres (`--metric`); real captures are scored in
shares of the camera spread, as `minutes_curve` does.
"""
from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np
import torch

from acesel_ros.cli.common import run_main
from acesel_ros.core import mapfile
from acesel_lab.presets import preset
from acesel_ros.core.encoder import load_encoder
from acesel_ros.core.mapcheck import check_map
from acesel_ros.core.maplayout import build_head
from acesel_ros.core.memory_build import scene_memory
from acesel_ros.core.prepared import prepare
from acesel_ros.core.scene_memory import PREFIX
from acesel_ros.data.ace_layout import read_ace_folder

from .head_recipes import cached_buffer
from .minutes_curve import score


def with_memory(map_path: Path, scene: Path, rows: int, dims: int, cache: Path, base: str) -> Path:
    """MAP_STEM_memory.acesel: the map with a scene memory of `rows` rows made from the cached
    buffer of `scene` (single-head maps)."""
    checked = check_map(map_path)
    if checked.info.num_heads != 1:
        raise ValueError(f"{map_path}: --add takes single-head maps, this one has {checked.info.num_heads}")
    cfg = preset(base, memory_rows=rows, memory_dims=dims)
    encoder, _ = load_encoder(None, torch.device("cpu"))
    buf = cached_buffer(scene, cache, cfg, encoder, torch.device("cpu"))
    head = build_head(checked.tensors, checked.info.head, 0)
    frames = [prepare(f, cfg.image_height, cfg.use_depth) for f in read_ace_folder(scene, "train")]
    mem = scene_memory(buf, [head], np.zeros(len(frames), np.int64), frames, cfg,
                       np.random.default_rng(0)).memory
    out = map_path.with_name(map_path.stem + "_memory.acesel")
    meta = {**checked.metadata, "memory_rows": mem.rows, "memory_dims": mem.dims}
    mapfile.save_map(out, {**checked.tensors, **mem.tensors()}, meta)
    return out


def without_memory(map_path: Path, folder: Path) -> Path:
    checked = check_map(map_path)
    out = folder / "no_memory.acesel"
    meta = {**checked.metadata, "memory_rows": 0}
    meta.pop("memory_dims", None)
    mapfile.save_map(out, {k: v for k, v in checked.tensors.items() if not k.startswith(PREFIX)}, meta)
    return out


def _main(argv) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--map", required=True)
    p.add_argument("--scene", required=True)
    p.add_argument("--metric", action="store_true", help="the scene is in metres (generated scenes)")
    p.add_argument("--add", type=int, default=0, help="rows of a memory to add from the cached buffer")
    p.add_argument("--dims", type=int, default=32)
    p.add_argument("--cache", default="runs/head_cache")
    p.add_argument("--base", default="cpu_wide", help="preset of the cached buffer")
    args = p.parse_args(argv)
    scene, map_path = Path(args.scene), Path(args.map)
    if args.add:
        map_path = with_memory(map_path, scene, args.add, args.dims, Path(args.cache), args.base)
        print(f"wrote {map_path}", flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        plain = without_memory(map_path, Path(tmp))
        for name, path in (("with the memory", map_path), ("without it", plain)):
            print(f"{name}: {score(scene, args.metric, path, 'cpu')}", flush=True)
    return 0


def main(argv=None) -> int:
    return run_main("memory_split", _main, argv)


if __name__ == "__main__":
    sys.exit(main())
