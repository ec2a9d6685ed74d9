"""SITE/retrieval.safetensors: what it holds and its writing.

Tensors: the mapping frames' descriptors (N x D, float16), their camera centres (N x 3), which
cells hold each frame (E x 2 pairs of frame and cell index: a frame held by several cells, the
overlap, has several) and the projection (its mean and matrix, site/describe.py). Metadata:
format and version, the encoder's sha256, the image height and GeM power the frames were pooled
at, and the cells' names (the pairs' cell indices point into it). `write_retrieval` fits the
projection on the frames' pooled vectors (the cell tasks', or encoded here for the frames that
lack one); site/retrieval.py reads the file back as untrusted input.
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Mapping, Optional, Sequence

import numpy as np
import torch

from ..core import mapfile
from ..core.encoder import CHANNELS, load_encoder, resolve_device
from ..core.errors import InputError
from ..core.frames import Frame
from .describe import GEM_P, fit_projection, pool_frames
from .manifest import RETRIEVAL_FILE

FORMAT = "acesel-retrieval"
FORMAT_VERSION = 1
MAX_FRAMES = 2_000_000
MAX_MEMBERSHIP = 16_000_000  # (frame, cell) pairs: frames held by several cells (overlap)

DESCRIPTORS, CENTRES, MEMBERSHIP = "descriptors", "centres", "membership"
MEAN, PROJECTION = "projection.mean", "projection.matrix"


def write_retrieval(site_dir, frames: Sequence[Frame], cells_of_frame: Sequence[Sequence[str]],
                    encoder_path=None, device: str = "auto", image_height: int = 480,
                    progress: bool = False,
                    pooled: Optional[Mapping[str, np.ndarray]] = None) -> Path:
    """Write SITE/retrieval.safetensors (atomically) over `frames`. `cells_of_frame[i]`: the
    names of the cells that hold frames[i]. `pooled`: frame name -> its pooled vector where
    already computed (the cell tasks'); every other frame is encoded here. Returns the path."""
    if len(frames) != len(cells_of_frame):
        raise ValueError(f"{len(frames)} frames but {len(cells_of_frame)} cell lists")
    if not 1 <= len(frames) <= MAX_FRAMES:
        raise InputError(f"retrieval: {len(frames)} frames (expected 1..{MAX_FRAMES})")
    dev = resolve_device(device)
    encoder, sha = load_encoder(encoder_path, dev)
    names: dict[str, int] = {}
    pairs, centres = [], []
    for i, (f, cells) in enumerate(zip(frames, cells_of_frame)):
        if f.pose is None:
            raise InputError(f"{f.source or f.name}: a mapping frame needs a pose")
        centres.append(np.asarray(f.pose, np.float64)[:3, 3])
        for c in cells:
            pairs.append((i, names.setdefault(str(c), len(names))))
    given = pooled or {}
    vectors = np.zeros((len(frames), CHANNELS), np.float32)
    missing = []
    for i, f in enumerate(frames):
        if f.name in given:
            vectors[i] = given[f.name]
        else:
            missing.append(i)
    if missing:
        vectors[missing] = pool_frames([frames[i] for i in missing], encoder, dev, image_height,
                                       progress)
    proj = fit_projection(vectors)
    tensors = {
        DESCRIPTORS: torch.from_numpy(proj.apply(vectors).astype(np.float16)),
        CENTRES: torch.from_numpy(np.stack(centres).astype(np.float32)),
        MEMBERSHIP: torch.tensor(pairs, dtype=torch.int32).reshape(-1, 2),
        MEAN: torch.from_numpy(proj.mean),
        PROJECTION: torch.from_numpy(proj.matrix),
    }
    meta = {"format": FORMAT, "format_version": FORMAT_VERSION, "encoder_sha256": sha,
            "image_height": int(image_height), "gem_p": GEM_P, "cells": list(names)}
    out = Path(site_dir) / RETRIEVAL_FILE
    mapfile.save_tensors(out, tensors, {mapfile.METADATA_KEY: json.dumps(meta)})
    return out
