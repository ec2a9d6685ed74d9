"""A scene memory: buffer features kept with their scene coordinates, searched by similarity.

A nearest-neighbour lookup among the encoder's features finds the right scene point far more
often than a head trained for a few minutes on a CPU (docs/experiments.md, "Where queries
fail: head against feature lookup"). The memory keeps N buffer rows: each row's key is its
feature whitened onto the buffer's top d principal directions (`core/whitening.py`), scaled to
unit length and stored as int8, and its coordinate is the row's depth point where the input had
depth, else its point triangulated from the mapping poses (`core/triangulation.py`), else the
trained head's prediction for it. A query cell's coordinate is that of the
key with the largest dot product (cosine similarity) with its own key. The localizer solves a
pose from these coordinates first, and falls back to the heads where it finds none.

Size: N (d + 12) bytes plus the projection and mean ((d + 1) x C float32): 50 000 rows of 32
dimensions are 2.3 MB. Cost per query, exact: one M x d by d x N product and an arg-max (M
cells), in chunks. On a CPU a memory of at least INDEX_MIN_ROWS rows is searched through an
inverted-file index (faiss IVFFlat) instead, built on the first search from the stored keys
alone (a map never carries index bytes): M x (nlist + rows in NPROBE lists) products.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from .whitening import Whitening, fit_whitening

PREFIX = "memory."
KEY_SCALE = 127.0  # unit-length keys are stored as round(127 x key) in int8
BLOCK = 128  # rows per block of the two-stage arg-max

# The index (`python -m acesel_lab.diagnostics.memory_index`, docs/benchmarks.md "Scene memory
# search: exact against an index"): IVFFlat over the int8 keys read as floats, nlist =
# IVF_LISTS_PER_ROOT x sqrt(N) lists, NPROBE of them searched per query cell. On encoder keys
# (d = 32) it returned the exact nearest row for 97 % of query cells at 10 k to 500 k rows, in
# 1/2.3 (10 k rows) to 1/10 (500 k) of the exact search's time. 4 sqrt(N) lists at nprobe 32
# reach 98 % in less search time from 200 k rows, but their k-means costs 8x as much at load.
INDEX_MIN_ROWS = 20_000  # below: exact, whose cost is small there (10 k rows: 2.3x the index's)
IVF_LISTS_PER_ROOT = 1
NPROBE = 16
IVF_TRAIN_PER_LIST = 64  # k-means training rows per list, drawn with IVF_SEED (a bounded load cost;
IVF_ITERATIONS = 10  # faiss's default 256 rows x 25 iterations gave the same recall, 6-10x the time)
IVF_SEED = 1234
# k-means runs on one thread: torch and faiss each bring their own OpenMP runtime, whose idle
# threads spin; k-means' many short parallel loops on 2 threads then took 2.4 s against 0.1-0.2 s
# on one (10 000 rows, 100 lists, 2 shared cores). Searches (one parallel loop) use torch's count.


@dataclass
class SceneMemory:
    mean: torch.Tensor  # C, float32: the whitening's feature mean
    proj: torch.Tensor  # d x C, float32: the whitening's projection
    keys: torch.Tensor  # N x d, int8: unit-length whitened keys x 127
    coords: torch.Tensor  # N x 3, float32: scene coordinates (world frame, metres)

    def __post_init__(self):
        self._keys_t = None  # d x N float32 copy of the keys, made on the first exact search
        self._index = None  # the faiss index, built on the first indexed search (False: none)

    @property
    def rows(self) -> int:
        return int(self.keys.shape[0])

    @property
    def dims(self) -> int:
        return int(self.keys.shape[1])

    def query_keys(self, feats: torch.Tensor) -> torch.Tensor:
        """M x C features -> M x d unit-length keys."""
        return F.normalize(Whitening(self.mean, self.proj).apply(feats), dim=1)

    @torch.no_grad()
    def nearest(self, feats: torch.Tensor, chunk: int = 256) -> torch.Tensor:
        """M x C features -> the index (M, int64) of each one's most similar row: through the
        index (`indexed_nearest`) on a CPU from INDEX_MIN_ROWS rows where faiss is installed,
        else exactly (`exact_nearest`)."""
        index = self._index_for(feats.device)
        if index is not None:
            return self.indexed_nearest(feats, index, chunk)
        return self.exact_nearest(feats, chunk)

    def _index_for(self, device):
        """The index that a search on `device` goes through (built on the first call), or None
        where it searches exactly: off the CPU, below INDEX_MIN_ROWS rows, or without faiss."""
        if torch.device(device).type == "cpu" and self.rows >= INDEX_MIN_ROWS:
            return self.search_index()
        return None

    def prepare(self, device) -> None:
        """Build now what the first search on `device` would build (the index, or the exact
        search's key copy), so that a loaded map's first query costs no more than the next."""
        if self._index_for(device) is None:
            self._search_keys(torch.device(device))

    def search_index(self):
        """The faiss IVFFlat index of the keys, built on the first call (None where faiss is not
        installed). Built from the stored keys only: k-means on IVF_TRAIN_PER_LIST x nlist rows
        drawn with a fixed seed, so one map gives one index."""
        if self._index is None:
            try:
                import faiss
            except ImportError:
                self._index = False
                return None
            keys = (self.keys.float() / KEY_SCALE).numpy()
            nlist = max(1, min(self.rows, int(round(IVF_LISTS_PER_ROOT * np.sqrt(self.rows)))))
            index = faiss.IndexIVFFlat(faiss.IndexFlatIP(self.dims), self.dims, nlist, faiss.METRIC_INNER_PRODUCT)
            index.cp.seed = IVF_SEED
            index.cp.niter = IVF_ITERATIONS
            index.cp.max_points_per_centroid = IVF_TRAIN_PER_LIST
            index.cp.min_points_per_centroid = 1  # small memories (tests) train on what they have
            faiss.omp_set_num_threads(1)  # one thread: see the note at IVF_SEED
            index.train(keys)
            faiss.omp_set_num_threads(torch.get_num_threads())
            index.add(keys)
            index.nprobe = NPROBE
            self._index = index
        return self._index or None

    @torch.no_grad()
    def indexed_nearest(self, feats: torch.Tensor, index, chunk: int = 256) -> torch.Tensor:
        """M x C features on the CPU -> the index of each one's most similar row among the rows
        of its NPROBE nearest lists (the exact nearest for ~97 % of query cells on encoder keys,
        a row of nearly its similarity for the rest). A cell whose lists hold no row at all is
        searched exactly."""
        import faiss

        faiss.omp_set_num_threads(torch.get_num_threads())
        q = self.query_keys(feats.float()).contiguous().numpy()
        out = torch.from_numpy(index.search(q, 1)[1][:, 0].astype(np.int64))
        missing = torch.nonzero(out < 0).reshape(-1)
        if len(missing):
            out[missing] = self.exact_nearest(feats[missing], chunk)
        return out

    @torch.no_grad()
    def exact_nearest(self, feats: torch.Tensor, chunk: int = 256) -> torch.Tensor:
        """M x C features -> the index (M, int64) of each one's most similar row, exactly.

        Exact search in chunks of query rows, into one reused similarity buffer (allocating it
        per chunk costs more than the product). The arg-max runs in two stages, the maxima of
        blocks of BLOCK rows and then the arg-max inside the best block, about 3x faster on a
        CPU than one arg-max over all rows. Padding rows carry a similarity of -3 (below any
        cosine) through one extra key dimension."""
        kt = self._search_keys(feats.device)
        q = torch.cat([self.query_keys(feats), torch.ones(len(feats), 1, device=feats.device)], 1)
        width = kt.shape[1]
        sims = torch.empty(min(chunk, len(q)), width, device=feats.device)
        out = torch.empty(len(q), dtype=torch.int64, device=feats.device)
        for s in range(0, len(q), chunk):
            part = q[s:s + chunk]
            o = sims[:len(part)]
            torch.mm(part, kt, out=o)
            blocks = o.view(len(part), width // BLOCK, BLOCK)
            best = blocks.amax(2).argmax(1)
            within = blocks[torch.arange(len(part), device=feats.device), best].argmax(1)
            out[s:s + len(part)] = best * BLOCK + within
        return out

    def _search_keys(self, device) -> torch.Tensor:
        """(d + 1) x N' float32 keys for the search (N' = rows padded to a multiple of BLOCK)."""
        if self._keys_t is None or self._keys_t.device != device:
            n, pad = self.rows, (-self.rows) % BLOCK
            keys = torch.cat([self.keys.float() / KEY_SCALE, torch.zeros(pad, self.dims)])
            bias = torch.cat([torch.zeros(n), torch.full((pad,), -3.0)])
            self._keys_t = torch.cat([keys, bias[:, None]], 1).T.contiguous().to(device)
        return self._keys_t

    @torch.no_grad()
    def lookup(self, feats: torch.Tensor) -> torch.Tensor:
        """M x C features -> M x 3 scene coordinates (those of the most similar rows)."""
        return self.coords.to(feats.device)[self.nearest(feats)]

    def predict_map(self, feats: torch.Tensor) -> torch.Tensor:
        """1 x C x H x W (or C x H x W) feature map -> H x W x 3 coordinates, as a head's."""
        if feats.dim() == 4:
            feats = feats[0]
        c, h, w = feats.shape
        return self.lookup(feats.reshape(c, h * w).T.float()).reshape(h, w, 3)

    def tensors(self) -> dict[str, torch.Tensor]:
        """The memory's tensors as a map stores them."""
        return {PREFIX + "mean": self.mean.cpu().float().contiguous(),
                PREFIX + "proj": self.proj.cpu().float().contiguous(),
                PREFIX + "keys": self.keys.cpu().to(torch.int8).contiguous(),
                PREFIX + "coords": self.coords.cpu().float().contiguous()}

    @classmethod
    def from_tensors(cls, tensors) -> "SceneMemory | None":
        """The memory of a checked map's tensors; None if the map has none."""
        if PREFIX + "keys" not in tensors:
            return None
        return cls(*(tensors[PREFIX + k] for k in ("mean", "proj", "keys", "coords")))


def memory_specs(rows: int, dims: int, channels: int) -> dict[str, tuple[tuple[int, ...], torch.dtype]]:
    """Name -> (shape, dtype) of the tensors of a memory of `rows` keys of `dims` dimensions."""
    return {PREFIX + "mean": ((channels,), torch.float32),
            PREFIX + "proj": ((dims, channels), torch.float32),
            PREFIX + "keys": ((rows, dims), torch.int8),
            PREFIX + "coords": ((rows, 3), torch.float32)}


def memory_keys(feats: torch.Tensor, dims: int, rng: np.random.Generator,
                white: Whitening | None = None) -> tuple[Whitening, torch.Tensor]:
    """The whitening onto `dims` dimensions (fitted on the N x C rows `feats` unless a whitening
    of at least `dims` is given) and the rows' N x d int8 keys under it, as a memory stores them."""
    if white is None or white.dims < dims:
        white = fit_whitening(feats, dims, rng)
    white = Whitening(white.mean, white.proj[:dims].contiguous())
    keys = F.normalize(white.apply(feats), dim=1)
    return white, (keys * KEY_SCALE).round().clamp(-127, 127).to(torch.int8).cpu()


def build_memory(feats: torch.Tensor, coords: torch.Tensor, dims: int, rng: np.random.Generator,
                 white: Whitening | None = None) -> SceneMemory:
    """A memory of the N x C feature rows `feats` with their N x 3 `coords`, keyed on `dims`
    whitened dimensions (`memory_keys`)."""
    white, keys = memory_keys(feats, dims, rng, white)
    return SceneMemory(white.mean.cpu(), white.proj.cpu(), keys, coords.detach().float().cpu().contiguous())
