"""Which buffer rows a map's scene memory keeps (`memory_selection`).

- `random` (the default): `memory_rows` rows drawn uniformly from the buffer. The buffer itself
  holds the sampling strategy's cells (attention ∩ edges by default), so these rows are already
  the paper's informative features.
- `coverage`: spread evenly over the scene. Rows with a known scene coordinate (depth, given or
  recovered from the poses) are binned in a voxel grid whose cell is sized for about
  COVERAGE_ROWS_PER_VOXEL kept rows a voxel, rows without one by their mapping frame; rows are
  then taken round-robin over the bins (each bin's first row in random order, then each bin's
  second, ...), so sparse regions keep all they have and dense ones are thinned.
- `frames`: the same round-robin over the mapping frames only (each frame an equal share).
- `distinct`: rows whose features have few near neighbours among the buffer's: of up to
  DISTINCT_CANDIDATES x `memory_rows` rows drawn at random, those whose mean similarity to
  their DISTINCT_K nearest neighbours among DISTINCT_REFERENCE other rows (centred features
  on their top 64 principal directions, unit length, inner product) is lowest. Repeated
  texture and plain regions give many near neighbours.
- `attention`: the rows whose cells rank highest by attention score within their own image
  (the buffer's `attention`, recorded when this selection is asked), ties in random order.
- `attention_edge`: rows whose cells are in their image's attention ∩ edge set (the paper's
  selection, the buffer's `informative`) first, in random order, then the others at random.
  With the default sampling nearly every buffer row is in that set already; with another
  sampling it puts the paper's selection into the memory only.

Every selection returns sorted row indices, at most `memory_rows` of them, drawn with `rng` only.
"""
from __future__ import annotations

import numpy as np
import torch

from .buffer import Buffer
from .config import MEMORY_SELECTIONS, check_choice
from .errors import ConfigError

COVERAGE_ROWS_PER_VOXEL = 4
DISTINCT_CANDIDATES = 2
DISTINCT_K = 8
DISTINCT_REFERENCE = 10_000


def round_robin(groups: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """`n` indices into `groups` (a group id per row), taken a row per group in turn: every
    row's rank within its group (random order) decides, ties in random order."""
    order = rng.permutation(len(groups))
    g = groups[order]
    by_group = np.argsort(g, kind="stable")
    sorted_g = g[by_group]
    starts = np.r_[0, np.flatnonzero(sorted_g[1:] != sorted_g[:-1]) + 1]
    sizes = np.diff(np.r_[starts, len(g)])
    rank = np.empty(len(g), np.int64)
    rank[by_group] = np.arange(len(g)) - np.repeat(starts, sizes)
    take = np.lexsort((rng.random(len(g)), rank))[:n]
    return order[take]


def voxel_groups(gt: np.ndarray, known: np.ndarray, frame: np.ndarray, n: int) -> np.ndarray:
    """A bin per row: its voxel where its coordinate is known, else its frame (negative ids)."""
    groups = -1 - frame.astype(np.int64)
    pts = gt[known]
    if len(pts) >= 2:
        lo, hi = np.percentile(pts, 1, axis=0), np.percentile(pts, 99, axis=0)
        extent = np.maximum(hi - lo, 1e-3)
        share = n * len(pts) / max(len(gt), 1)  # the kept rows with a coordinate, about
        voxels = max(share / COVERAGE_ROWS_PER_VOXEL, 1.0)
        edge = float(np.prod(extent) / voxels) ** (1.0 / 3.0)
        cell = np.floor((pts - lo) / edge).astype(np.int64)
        cell -= cell.min(0)
        dims = cell.max(0) + 1
        groups[known] = (cell[:, 0] * dims[1] + cell[:, 1]) * dims[2] + cell[:, 2]
    return groups


def distinct_rows(feats: torch.Tensor, n: int, rng: np.random.Generator) -> np.ndarray:
    """The `n` rows of `feats` with the lowest mean similarity to their nearest neighbours."""
    m = min(len(feats), DISTINCT_CANDIDATES * n)
    cand = np.sort(rng.choice(len(feats), m, replace=False))
    if m <= n:
        return cand
    x = feats[torch.from_numpy(cand)].float()
    x = x - x.mean(0)
    ref = torch.from_numpy(rng.choice(m, min(m, DISTINCT_REFERENCE), replace=False))
    _, _, v = torch.linalg.svd(x[ref], full_matrices=False)
    y = x @ v[:64].T
    y = torch.nn.functional.normalize(y, dim=1)
    r = y[ref]
    density = torch.empty(m)
    for s in range(0, m, 4096):  # k-NN in blocks against the reference rows
        sims = y[s:s + 4096] @ r.T
        sims[sims > 1 - 1e-6] = -2.0  # a row is not its own neighbour
        density[s:s + 4096] = sims.topk(DISTINCT_K, dim=1).values.mean(1)
    keep = torch.argsort(density)[:n].numpy()
    return np.sort(cand[keep])


def ranked_rows(score: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """The `n` rows of highest `score`, ties in random order."""
    return np.lexsort((rng.random(len(score)), -score))[:n]


def select_rows(selection: str, n: int, buf: Buffer, rng: np.random.Generator) -> np.ndarray:
    """Sorted indices of the rows the memory keeps (at most `n` of the buffer's rows)."""
    check_choice("memory_selection", "selection", selection, MEMORY_SELECTIONS)
    total = len(buf)
    n = min(int(n), total)
    if selection == "random":
        return np.sort(rng.choice(total, n, replace=False))
    if selection == "coverage":
        groups = voxel_groups(buf.gt.numpy(), buf.gt_valid.numpy(), buf.frame.numpy(), n)
        return np.sort(round_robin(groups, n, rng))
    if selection == "frames":
        return np.sort(round_robin(buf.frame.numpy().astype(np.int64), n, rng))
    if selection == "distinct":
        return distinct_rows(buf.feats, n, rng)
    if buf.attention is None or buf.informative is None:
        raise ConfigError("memory_selection", f"{selection}: the buffer was filled without its "
                          "rows' attention (fill it with this memory_selection set)")
    if selection == "attention":
        return np.sort(ranked_rows(buf.attention.numpy().astype(np.float64), n, rng))
    return np.sort(ranked_rows(buf.informative.numpy().astype(np.float64), n, rng))
