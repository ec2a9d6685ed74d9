"""Building a map's scene memory at mapping time: which buffer rows it keeps and the scene
coordinate each row is labelled with (its depth point, else its point triangulated from the
mapping poses, else its head's prediction). The memory itself, its storage and its search
are `core/scene_memory.py`."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from .buffer import Buffer
from .config import MappingConfig
from .head import RegressionHead
from .memory_rows import select_rows
from .prepared import PreparedFrame
from .scene_memory import KEY_SCALE, SceneMemory, memory_keys
from .triangulation import triangulate_rows


@dataclass
class BuiltMemory:
    memory: SceneMemory
    depth_rows: int  # rows labelled with their depth point
    triangulated_rows: int  # rows labelled by triangulation from the mapping poses
    head_rows: int  # rows labelled with their head's prediction


@torch.no_grad()
def scene_memory(buf: Buffer, heads: list[RegressionHead], labels: np.ndarray, frames: list[PreparedFrame],
                 cfg: MappingConfig, rng: np.random.Generator) -> BuiltMemory:
    """The scene memory of `memory_rows` buffer rows (`memory_selection`: core/memory_rows.py,
    at random by default). Each row's coordinate is
    its depth point where it has one (the input's depth, or depth recovered from the poses:
    `core/pose_depth.py`); else its point triangulated from the
    other memory rows it matches in other mapping frames (`core/triangulation.py`) where that
    holds; else the prediction of the head of its frame's region (`labels`: frame -> head)."""
    rows = torch.from_numpy(select_rows(cfg.memory_selection, cfg.memory_rows, buf, rng))
    known = buf.gt_valid[rows]
    feats = buf.feats[rows]
    white, keys = memory_keys(feats, cfg.memory_dims, rng)
    coords = torch.zeros(len(rows), 3)
    coords[known] = buf.gt[rows][known].float()
    tri = triangulate_rows(keys.float() / KEY_SCALE, buf.frame[rows], buf.pix[rows], ~known,
                           np.stack([f.K for f in frames]), np.stack([f.c2w for f in frames]))
    coords[tri.valid] = tri.points[tri.valid]  # only rows asked (~known) are ever valid
    rest = ~known & ~tri.valid
    head_of = torch.from_numpy(np.asarray(labels, np.int64))[buf.frame[rows]]
    for j, head in enumerate(heads):  # only the rows left unlabelled ask a head
        mine = torch.nonzero((head_of == j) & rest).reshape(-1)
        dev = next(head.parameters()).device
        for s in range(0, len(mine), 65536):
            part = mine[s:s + 65536]
            coords[part] = head(feats[part].to(dev).float()).cpu()
    memory = SceneMemory(white.mean.cpu(), white.proj.cpu(), keys, coords.contiguous())
    return BuiltMemory(memory, int(known.sum()), int(tri.valid.sum()), int(rest.sum()))
