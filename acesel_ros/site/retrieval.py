"""Global descriptors: which cells of a site a query image shows.

One vector per image from the encoder's stride-8 feature map (1 x C x h x w): GeM pooling
(p = 3) of the rectified features, L2-normalised, then a PCA fitted on the site's own mapping
frames (mean and the top `MAX_DIMS` principal directions, stored in the file), L2-normalised
again. `write_retrieval` takes the frames' pooled vectors (the cell tasks', site/pooled.py,
or encodes the frames it lacks) and writes `retrieval.safetensors`
beside `site.json`: the frames' descriptors, their camera centres, which cells hold each frame
and the projection. `RetrievalIndex.load` treats that file as untrusted input (names, dtypes,
shapes, sizes, finite values, indices in range; one-line InputError naming the file and the
tensor) and `top_cells` ranks cells by their best-matching frame through an exact faiss
inner-product index (numpy where faiss is not installed).
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Mapping, Optional, Sequence

import numpy as np
import torch

from ..core import mapfile
from ..core.encoder import CHANNELS, load_encoder, normalise_grey, resolve_device
from ..core.errors import InputError
from ..core.frames import Frame, resize_to_height, to_grey

FILE_NAME = "retrieval.safetensors"
FORMAT = "acesel-retrieval"
FORMAT_VERSION = 1
GEM_P = 3.0
MAX_DIMS = 128  # descriptor length after the PCA
MIN_PCA_FRAMES = 9  # fewer frames: no PCA (the pooled vector itself, C long)
MAX_FRAMES = 2_000_000
MAX_MEMBERSHIP = 16_000_000  # (frame, cell) pairs: frames held by several cells (overlap)
MAX_CELLS = 100_000
_EPS = 1e-6

DESCRIPTORS, CENTRES, MEMBERSHIP = "descriptors", "centres", "membership"
MEAN, PROJECTION = "projection.mean", "projection.matrix"


@torch.no_grad()
def gem(feats: torch.Tensor, p: float = GEM_P) -> np.ndarray:
    """1 x C x h x w features -> C float32: GeM pooling of the rectified features, unit length."""
    x = feats.detach().float().reshape(feats.shape[-3], -1).clamp(min=_EPS)
    v = x.pow(p).mean(1).pow(1.0 / p).cpu().numpy().astype(np.float32)
    return v / max(float(np.linalg.norm(v)), _EPS)


def _unit_rows(x: np.ndarray) -> np.ndarray:
    x = np.asarray(x, np.float32)
    return x / np.maximum(np.linalg.norm(x, axis=1, keepdims=True), _EPS)


@dataclass(frozen=True)
class Projection:
    """Pooled vector (C) -> descriptor (D): (v - mean) @ matrix.T, unit length."""
    mean: np.ndarray  # C float32
    matrix: np.ndarray  # D x C float32

    @property
    def dims(self) -> int:
        return int(self.matrix.shape[0])

    def apply(self, pooled: np.ndarray) -> np.ndarray:
        """N x C (or C) pooled vectors -> N x D (or D) unit descriptors."""
        x = np.asarray(pooled, np.float32)
        out = _unit_rows((x.reshape(-1, x.shape[-1]) - self.mean) @ self.matrix.T)
        return out if x.ndim == 2 else out[0]


def fit_projection(pooled: np.ndarray, dims: int = MAX_DIMS) -> Projection:
    """PCA of the N x C pooled vectors onto min(dims, N - 1) directions; below MIN_PCA_FRAMES
    frames the identity (no centring)."""
    x = np.asarray(pooled, np.float64)
    n, c = x.shape
    if n < MIN_PCA_FRAMES:
        return Projection(np.zeros(c, np.float32), np.eye(c, dtype=np.float32))
    mean = x.mean(0)
    _, _, vt = np.linalg.svd(x - mean, full_matrices=False)
    d = min(dims, n - 1, c)
    return Projection(mean.astype(np.float32), np.ascontiguousarray(vt[:d], np.float32))


def describe(feats: torch.Tensor, projection: Optional[Projection] = None) -> np.ndarray:
    """1 x C x h x w features -> one float32 unit vector (the pooled one, or projected)."""
    v = gem(feats)
    return v if projection is None else projection.apply(v)


@torch.no_grad()
def encode_image(encoder, device: torch.device, image: np.ndarray, K: np.ndarray,
                 height: int) -> torch.Tensor:
    """An image (grey or RGB) at `height` pixels -> the encoder's 1 x C x h x w features."""
    grey, _ = resize_to_height(to_grey(image), K, height)
    x = normalise_grey(torch.from_numpy(np.ascontiguousarray(grey))[None, None].to(device))
    return encoder(x)


def pool_frames(frames: Sequence[Frame], encoder, device: torch.device, image_height: int,
                progress: bool = False) -> np.ndarray:
    """N x C float32: each frame's GeM-pooled encoder features at `image_height` (unit rows)."""
    from tqdm import tqdm

    out = np.zeros((len(frames), CHANNELS), np.float32)
    for i, f in enumerate(tqdm(frames, desc="retrieval", unit="img", disable=not progress)):
        out[i] = gem(encode_image(encoder, device, f.load_image(), f.K, int(image_height)))
    return out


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
    out = Path(site_dir) / FILE_NAME
    mapfile.save_tensors(out, tensors, {mapfile.METADATA_KEY: json.dumps(meta)})
    return out


# ----- loading (untrusted) -----
def _meta(label: str, header: mapfile.Header, encoder_sha256: Optional[str]) -> dict:
    try:
        meta = json.loads(header.metadata.get(mapfile.METADATA_KEY, ""))
    except ValueError:
        meta = None
    if not isinstance(meta, dict):
        raise InputError(f"{label}: no {mapfile.METADATA_KEY!r} metadata (not a retrieval file)")
    if meta.get("format") != FORMAT:
        raise InputError(f"{label}: format {meta.get('format')!r}, expected {FORMAT!r}")
    if meta.get("format_version") != FORMAT_VERSION:
        raise InputError(f"{label}: format_version {meta.get('format_version')!r} is not "
                         f"supported (expected {FORMAT_VERSION})")
    sha = meta.get("encoder_sha256")
    if not isinstance(sha, str) or len(sha) != 64:
        raise InputError(f"{label}: encoder_sha256 {sha!r} is not a sha256")
    if encoder_sha256 is not None and sha != encoder_sha256:
        raise InputError(f"{label}: made with encoder {sha[:12]}, but the site's encoder is "
                         f"{encoder_sha256[:12]}")
    h = meta.get("image_height")
    if type(h) is not int or not 8 <= h <= 4096:
        raise InputError(f"{label}: image_height {h!r} is out of range (expected 8..4096)")
    p = meta.get("gem_p")
    if p != GEM_P:
        raise InputError(f"{label}: gem_p {p!r} (this version pools with p = {GEM_P:g})")
    cells = meta.get("cells")
    if (not isinstance(cells, list) or not 1 <= len(cells) <= MAX_CELLS
            or not all(isinstance(c, str) for c in cells) or len(set(cells)) != len(cells)):
        raise InputError(f"{label}: cells must be 1..{MAX_CELLS} unique names")
    return meta


def _shapes(label: str, header: mapfile.Header) -> tuple[int, int, int]:
    """(frames N, descriptor length D, membership pairs E) from the header, every tensor
    checked for its dtype and shape before any data is read."""
    t = header.tensors
    want = {DESCRIPTORS: ("F16", "F32"), CENTRES: ("F32",), MEMBERSHIP: ("I32",),
            MEAN: ("F32",), PROJECTION: ("F32",)}
    extra = sorted(set(t) - set(want))
    if extra:
        raise InputError(f"{label}: unexpected tensor {extra[0]}")
    for name, dtypes in want.items():
        if name not in t:
            raise InputError(f"{label}: tensor {name} is missing")
        if t[name].dtype not in dtypes:
            raise InputError(f"{label}: tensor {name} has dtype {t[name].dtype}, expected "
                             f"{' or '.join(dtypes)}")
    desc = t[DESCRIPTORS].shape
    if len(desc) != 2 or not 1 <= desc[0] <= MAX_FRAMES or not 1 <= desc[1] <= CHANNELS:
        raise InputError(f"{label}: tensor {DESCRIPTORS} has shape {list(desc)}, expected "
                         f"N x D with N in 1..{MAX_FRAMES} and D in 1..{CHANNELS}")
    n, d = desc
    memb = t[MEMBERSHIP].shape
    if len(memb) != 2 or memb[1] != 2 or not 1 <= memb[0] <= MAX_MEMBERSHIP:
        raise InputError(f"{label}: tensor {MEMBERSHIP} has shape {list(memb)}, expected E x 2 "
                         f"with E in 1..{MAX_MEMBERSHIP}")
    for name, shape in ((CENTRES, (n, 3)), (MEAN, (CHANNELS,)), (PROJECTION, (d, CHANNELS))):
        if tuple(t[name].shape) != shape:
            raise InputError(f"{label}: tensor {name} has shape {list(t[name].shape)}, "
                             f"expected {list(shape)}")
    return n, d, memb[0]


@dataclass
class RetrievalIndex:
    path: str
    encoder_sha256: str
    image_height: int  # the height the descriptors were computed at (queries too)
    projection: Projection
    descriptors: np.ndarray  # N x D float32, unit rows
    centres: np.ndarray  # N x 3 float32, camera centres of the mapping frames
    cell_names: tuple[str, ...]  # the site's cells (the names given to `load`)
    frame_cells: list[np.ndarray]  # per frame, the indices (into cell_names) of its cells

    def __post_init__(self):
        self._index = None  # the faiss index, made on the first search (False: no faiss)
        self._where = {c: i for i, c in enumerate(self.cell_names)}

    @property
    def frames(self) -> int:
        return int(self.descriptors.shape[0])

    @classmethod
    def load(cls, path, cell_names: Iterable[str],
             encoder_sha256: Optional[str] = None) -> "RetrievalIndex":
        """Read and check a retrieval file against the site's cell names (and encoder)."""
        header = mapfile.read_header(path, "retrieval file", InputError)
        label = header.label
        meta = _meta(label, header, encoder_sha256)
        n, d, _ = _shapes(label, header)
        names = tuple(cell_names)
        where = {c: i for i, c in enumerate(names)}
        unknown = [c for c in meta["cells"] if c not in where]
        if unknown:
            raise InputError(f"{label}: cells names {unknown[0]!r}, which the site does not have")
        tensors = mapfile.read_data(header, InputError)
        arrays = {}
        for name, t in tensors.items():
            a = t.float().numpy() if t.is_floating_point() else t.numpy()
            if t.is_floating_point() and not np.isfinite(a).all():
                raise InputError(f"{label}: tensor {name} holds non-finite values (NaN or inf)")
            arrays[name] = a
        desc = arrays[DESCRIPTORS]
        norms = np.linalg.norm(desc, axis=1)
        if (np.abs(norms - 1.0) > 0.02).any():
            raise InputError(f"{label}: tensor {DESCRIPTORS} holds a row of length "
                             f"{float(norms[np.abs(norms - 1.0) > 0.02][0]):.3g}, not unit length")
        memb = arrays[MEMBERSHIP].astype(np.int64)
        for col, limit, what in ((0, n, "frame"), (1, len(meta["cells"]), "cell")):
            bad = (memb[:, col] < 0) | (memb[:, col] >= limit)
            if bad.any():
                raise InputError(f"{label}: tensor {MEMBERSHIP} names {what} "
                                 f"{int(memb[bad][0, col])}, out of range 0..{limit - 1}")
        to_site = np.array([where[c] for c in meta["cells"]], np.int64)
        order = np.argsort(memb[:, 0], kind="stable")
        frame_of, cell_of = memb[order, 0], to_site[memb[order, 1]]
        bounds = np.searchsorted(frame_of, np.arange(n + 1))
        frame_cells = [cell_of[bounds[i]:bounds[i + 1]] for i in range(n)]
        proj = Projection(arrays[MEAN].astype(np.float32), arrays[PROJECTION].astype(np.float32))
        return cls(str(path), meta["encoder_sha256"], meta["image_height"], proj,
                   _unit_rows(desc), arrays[CENTRES].astype(np.float32), names, frame_cells)

    def describe(self, feats: torch.Tensor) -> np.ndarray:
        """A query's features (at `image_height`) -> its D-long descriptor."""
        return describe(feats, self.projection)

    def _search(self, q: np.ndarray, m: int) -> np.ndarray:
        """Indices of the m frames most similar to q, best first."""
        if self._index is None:
            try:
                import faiss
            except ImportError:
                self._index = False
            else:
                index = faiss.IndexFlatIP(self.descriptors.shape[1])
                index.add(np.ascontiguousarray(self.descriptors))
                self._index = index
        if self._index is False:
            sims = self.descriptors @ q
            return np.argsort(-sims, kind="stable")[:m]
        _, idx = self._index.search(np.ascontiguousarray(q[None], np.float32), m)
        return idx[0][idx[0] >= 0]

    def top_cells(self, desc: np.ndarray, k: int,
                  allowed: Optional[Iterable[str]] = None) -> list[tuple[str, float]]:
        """The k cells (among `allowed`, default all) whose best-matching frame is most
        similar to `desc`: (name, that frame's cosine similarity), best first."""
        if k <= 0:
            return []
        q = np.asarray(desc, np.float32).reshape(-1)
        if q.shape[0] != self.descriptors.shape[1] or not np.isfinite(q).all():
            raise ValueError(f"descriptor of length {q.shape[0]}, the index holds "
                             f"{self.descriptors.shape[1]}")
        q = q / max(float(np.linalg.norm(q)), _EPS)
        ok = None if allowed is None else {self._where[c] for c in allowed if c in self._where}
        m = min(self.frames, max(32, 4 * k))
        while True:
            found = self._first_cells(q, self._search(q, m), k, ok)
            if len(found) >= k or m >= self.frames:
                return [(self.cell_names[c], s) for c, s in found.items()]
            m = min(self.frames, 4 * m)

    def _first_cells(self, q, frames, k, ok) -> dict[int, float]:
        """The first k cells (in `ok`, if given) of the frames in order, with the similarity
        of the first frame of each."""
        found: dict[int, float] = {}
        for i in frames:
            for c in self.frame_cells[int(i)]:
                c = int(c)
                if (ok is None or c in ok) and c not in found:
                    found[c] = float(self.descriptors[int(i)] @ q)
                    if len(found) == k:
                        return found
        return found
