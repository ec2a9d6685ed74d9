"""Which cells of a site a query image shows: the site's retrieval file, read back as untrusted
input, and the search.

`RetrievalIndex.load` checks the file (site/retrieval_file.py) before using any of it: names,
dtypes, shapes and sizes from the header before the data is read, then finite values, unit
rows and indices in range (one-line InputError naming the file and the tensor); its cells must
be the site's. `describe` turns a query's features into its descriptor (site/describe.py, with
the file's projection) and `top_cells` ranks cells by their best-matching frame through an
exact faiss inner-product index (numpy where faiss is not installed).
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Iterable, Optional

import numpy as np
import torch

from ..core import mapfile
from ..core.encoder import CHANNELS
from ..core.errors import InputError
from .describe import EPS, GEM_P, Projection, describe, unit_rows
from .manifest import MAX_CELLS
from .retrieval_file import (CENTRES, DESCRIPTORS, FORMAT, FORMAT_VERSION, MAX_FRAMES,
                             MAX_MEMBERSHIP, MEAN, MEMBERSHIP, PROJECTION)
from .tensor_checks import check_finite, check_unit_rows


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
            arrays[name] = t.float().numpy() if t.is_floating_point() else t.numpy()
            if t.is_floating_point():
                check_finite(label, name, arrays[name])
        desc = arrays[DESCRIPTORS]
        check_unit_rows(label, DESCRIPTORS, desc)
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
                   unit_rows(desc), arrays[CENTRES].astype(np.float32), names, frame_cells)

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
        q = q / max(float(np.linalg.norm(q)), EPS)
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
