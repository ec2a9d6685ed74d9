"""Image + K -> pose, from a site (many cells, one place).

One encoder serves every cell: a query is encoded once (once per distinct model height, which
is one for a site mapped with one preset) and each chosen cell's memory / heads run on those
features (`Localizer.localize_features`). Cells are chosen by a pose prior when there is one
(the cells whose camera bounds, grown by `prior_margin_m`, contain the prior position, nearest
centre first) and otherwise, or when none of those finds a confident pose, by global retrieval
(site/retrieval.py) among the cells not tried yet. At most `cells_per_query` cells run per
step, in that order, so a query's cost does not grow with the size of the site; a cell whose
pose has at least `stop_inliers` inliers ends the step (a weaker confident pose lets the next
chosen cell run), so most queries run one cell. Of the poses found, the confident one with the
most inliers wins; the result names its cell.

Cell maps are loaded on a thread of their own (site/cell_loader.py; each through `check_map`,
against the site's encoder) and kept in a least-recently-used set of at most
`max_loaded_cells`; a cell whose map fails its check is set aside with its one-line error
(`broken`) and the others go on. By default a query waits for the cells it chooses (the best
answer, as the command line and evaluation want). With `background=True` (the node) a query
never waits on a load once any cell is loaded (a query before that waits for its first cell;
`warm_start` loads the first `max_loaded_cells` cells from the start, as the node's configure
does before its first image): it runs the chosen cells that are loaded, else the loaded cells
retrieval ranks best, and asks for the others; after each query the cell of its pose and the
cells around it (or, without a pose, the cells it wanted), then retrieval's next candidates,
are loaded ahead.
"""
from __future__ import annotations

import threading
import time
import weakref
from dataclasses import dataclass
from numbers import Integral
from pathlib import Path
from typing import Optional

import numpy as np
import torch

from ..core.encoder import load_encoder, resolve_device
from ..core.errors import InputError
from ..core.localizer import (LocalizationResult, Localizer, check_image_height, encode_query,
                              query_image, to_image_pixels)
from ..core.solver import SolverConfig
from .cell_loader import CellLoader
from .manifest import check_cell_map, read_site, site_file
from .options import SiteOptions
from .retrieval import RetrievalIndex

_DEFAULTS = SiteOptions()


@dataclass
class SiteResult(LocalizationResult):
    cell: str = ""  # the cell the result is from ("" when no cell could run)
    cells_tried: tuple[str, ...] = ()
    chosen_by: str = ""  # "prior", "retrieval" or "prior+retrieval"
    cells_loading: tuple[str, ...] = ()  # chosen, but not run: still loading (background)


@dataclass(frozen=True)
class SiteCounters:
    """What the site localizer did so far (for diagnostics)."""
    active_cell: str  # the cell of the last confident pose ("" before the first)
    loaded: tuple[str, ...]  # least recently used first
    loads: int
    evictions: int
    by_prior: int  # queries that went to the prior's cells
    by_retrieval: int  # queries that went (also) to retrieval
    broken: tuple[tuple[str, str], ...]  # (cell, one-line error) of cells that failed to load
    load_ms_last: float = 0.0
    load_ms_max: float = 0.0
    loads_pending: tuple[str, ...] = ()  # loading or asked for
    answered_while_loading: int = 0  # queries whose chosen cell was still loading


def _count(name: str, value, lo: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, Integral) or value < lo:
        raise InputError(f"{name}: expected an integer >= {lo}, got {value!r}")
    return int(value)


def prior_position(prior) -> Optional[np.ndarray]:
    """A 4x4 camera-to-world pose or an (x, y, z) position -> the position (3,), None for None;
    InputError for anything else or non-finite values."""
    if prior is None:
        return None
    p = np.asarray(prior, dtype=np.float64)
    if p.shape == (4, 4):
        p = p[:3, 3]
    if p.shape != (3,) or not np.isfinite(p).all():
        raise InputError(f"prior: expected a 4x4 pose or an x, y, z position of finite values, "
                         f"got shape {list(np.shape(prior))}")
    return p


class SiteLocalizer:
    def __init__(self, site_path, encoder_path=None, device: str = "auto",
                 max_loaded_cells: int = _DEFAULTS.max_loaded_cells,
                 cells_per_query: int = _DEFAULTS.cells_per_query,
                 min_inliers: Optional[int] = None, image_height: Optional[int] = None,
                 prior_margin_m: float = _DEFAULTS.prior_margin_m,
                 solver: Optional[SolverConfig] = None,
                 stop_inliers: int = _DEFAULTS.stop_inliers, background: bool = False,
                 cells_per_frame: int = 0, cell_heads: bool = _DEFAULTS.cell_heads,
                 warm_start: bool = False):
        self.max_loaded_cells = _count("max_loaded_cells", max_loaded_cells)
        self.cells_per_query = _count("cells_per_query", cells_per_query)
        self.stop_inliers = _count("stop_inliers", stop_inliers)
        self.cells_per_frame = _count("cells_per_frame", cells_per_frame, lo=0)
        check_image_height(image_height)
        if (isinstance(prior_margin_m, bool) or not isinstance(prior_margin_m, (int, float))
                or not np.isfinite(prior_margin_m) or prior_margin_m < 0):
            raise InputError(f"prior_margin_m: expected a number >= 0, got {prior_margin_m!r}")
        self.root = Path(site_path)
        self.site = read_site(self.root)
        self.device = resolve_device(device)
        self.encoder, self.encoder_sha = load_encoder(encoder_path, self.device)
        label = site_file(self.root)
        if self.site.encoder_sha256 != self.encoder_sha:
            raise InputError(f"{label}: the site was mapped with encoder "
                             f"{self.site.encoder_sha256[:12]}, but the encoder loaded is "
                             f"{self.encoder_sha[:12]} (give the site's encoder)")
        self.cells = {c.name: c for c in self.site.cells if c.status == "done"}
        if not self.cells:
            raise InputError(f"{label}: no cell is done (map the site again to finish it)")
        if self.site.retrieval is None:
            raise InputError(f"{label}: the site has no retrieval file (map it again)")
        self.retrieval = RetrievalIndex.load(self.root / self.site.retrieval,
                                             [c.name for c in self.site.cells], self.encoder_sha)
        self._names = list(self.cells)
        self._lo = np.array([self.cells[n].bounds_min for n in self._names], np.float64)
        self._hi = np.array([self.cells[n].bounds_max for n in self._names], np.float64)
        self._centre = np.array([self.cells[n].centre for n in self._names], np.float64)
        self.margin = float(prior_margin_m)
        self.image_height = int(image_height) if image_height else None
        self.min_inliers, self.solver = min_inliers, solver
        self.background = bool(background)
        self.cell_heads = bool(cell_heads)
        self._lock = threading.Lock()  # the counters, read from another thread
        self.by_prior = self.by_retrieval = self.answered_while_loading = 0
        self.active_cell = ""
        self._prior: Optional[np.ndarray] = None
        self._prior_failed = False  # the last query's prior cells found nothing (cells_per_frame)
        ref = weakref.WeakMethod(self._load_cell)  # the loader's thread keeps no site alive
        self._loader = CellLoader(lambda name: _call(ref, name), self.max_loaded_cells)
        if warm_start:  # cells load before the first query needs one
            self._loader.request(self._names[:self.max_loaded_cells])

    def close(self) -> None:
        """End the loader's thread and let the loaded cells go."""
        self._loader.close()

    def __del__(self):
        loader = getattr(self, "_loader", None)
        if loader is not None:
            loader.close()

    @property
    def broken(self) -> dict[str, str]:
        return self._loader.broken

    @property
    def loads(self) -> int:
        return self._loader.loads

    @property
    def evictions(self) -> int:
        return self._loader.evictions

    # ----- the prior -----
    @property
    def prior(self) -> Optional[np.ndarray]:
        return self._prior

    def set_prior(self, prior) -> None:
        """Where the camera is believed to be (a 4x4 pose or a position); None clears it."""
        self._prior = prior_position(prior)
        self._prior_failed = False

    def clear_prior(self) -> None:
        """The next query searches the whole site by retrieval."""
        self._prior = None
        self._prior_failed = False

    def cells_near(self, position) -> list[str]:
        """The done cells whose bounds grown by the margin contain `position`, nearest centre
        first (all of them; a query runs the first cells_per_query)."""
        p = prior_position(position)
        inside = np.all((self._lo - self.margin <= p) & (p <= self._hi + self.margin), axis=1)
        idx = np.flatnonzero(inside)
        order = idx[np.argsort(np.linalg.norm(self._centre[idx] - p, axis=1), kind="stable")]
        return [self._names[i] for i in order]

    # ----- cells -----
    def loaded_cells(self) -> tuple[str, ...]:
        return self._loader.loaded()

    def _load_cell(self, name: str) -> Localizer:
        """The cell's localizer (the loader's thread); InputError for a map that fails its check."""
        checked = check_cell_map(self.site, self.cells[name])
        return Localizer.from_checked(checked, self.encoder, self.encoder_sha, self.device,
                                      self.min_inliers, self.image_height, self.solver)

    def cell(self, name: str) -> Optional[Localizer]:
        """The cell's localizer, loaded now if needed (waiting for the loader); None for a cell
        whose map failed its check."""
        return self._loader.wait(name)

    def counters(self) -> SiteCounters:
        st = self._loader.stats()
        with self._lock:
            return SiteCounters(self.active_cell, self._loader.loaded(), st.loads,
                                st.evictions, self.by_prior, self.by_retrieval,
                                tuple(self.broken.items()), st.last_ms, st.max_ms, st.pending,
                                self.answered_while_loading)

    def diagnostic_values(self) -> list[tuple[str, str]]:
        """Key / value pairs for the node's /diagnostics."""
        c = self.counters()
        return [("site_cells", str(len(self.cells))),
                ("active_cell", c.active_cell or "none"),
                ("cells_loaded", ",".join(c.loaded)),
                ("cell_loads", str(c.loads)), ("cell_evictions", str(c.evictions)),
                ("cell_load_ms_last", f"{c.load_ms_last:.0f}"),
                ("cell_load_ms_max", f"{c.load_ms_max:.0f}"),
                ("cells_loading", ",".join(c.loads_pending)),
                ("queries_while_cell_loading", str(c.answered_while_loading)),
                ("queries_by_prior", str(c.by_prior)),
                ("queries_by_retrieval", str(c.by_retrieval)),
                ("cells_broken", str(len(c.broken))),
                ("last_cell_error", c.broken[-1][1] if c.broken else "")]

    # ----- queries -----
    def _encode(self, grey: np.ndarray) -> torch.Tensor:
        """The query's features, once for every cell (core/localizer.encode_query)."""
        return encode_query(self.encoder, grey, self.device)

    def localize(self, image: np.ndarray, K: np.ndarray, prior=None) -> SiteResult:
        """The best confident pose among the chosen cells. `prior` (a pose or a position)
        replaces the stored prior for this query; without either, retrieval chooses."""
        t0 = time.perf_counter()
        position = prior_position(prior) if prior is not None else self._prior
        encoded: dict[int, tuple[torch.Tensor, np.ndarray]] = {}
        grey_hw: dict[int, tuple[int, int]] = {}  # the query's size at each model height
        model_hw: dict[str, tuple[int, int]] = {}  # ... at each cell's
        timings = {"encoder_ms": 0.0, "retrieval_ms": 0.0, "cells_ms": 0.0}

        def features(height: int):
            if height not in encoded:
                t = time.perf_counter()
                grey, Ks = query_image(image, K, height)
                encoded[height] = (self._encode(grey), Ks)
                grey_hw[height] = grey.shape[:2]
                timings["encoder_ms"] += 1e3 * (time.perf_counter() - t)
            return encoded[height]

        retrieval_height = self.image_height or self.retrieval.image_height
        features(retrieval_height)  # bad input fails here, before any cell loads
        tried: list[str] = []
        skipped: list[str] = []  # chosen, still loading (background)
        results: list[tuple[str, LocalizationResult]] = []
        desc = None

        cap = self.cells_per_frame or len(self._names) + 1

        def run(names, wait: bool):
            t = time.perf_counter()
            for name in names:
                if len(results) >= cap:
                    break
                loc = self._loader.get(name)
                if loc is None and name not in self.broken:
                    if not wait and self._loader.loaded():  # nothing loaded yet: wait for one
                        skipped.append(name)
                        continue
                    loc = self._loader.wait(name)
                tried.append(name)
                if loc is not None:
                    feats, Ks = features(loc.image_height)
                    model_hw[name] = grey_hw[loc.image_height]
                    r = loc.localize_features(feats, Ks, heads=self.cell_heads)
                    results.append((name, r))
                    if r.ok and r.inliers >= self.stop_inliers:
                        break
            timings["cells_ms"] += 1e3 * (time.perf_counter() - t)

        def describe():
            t = time.perf_counter()
            d = self.retrieval.describe(features(retrieval_height)[0])
            timings["retrieval_ms"] += 1e3 * (time.perf_counter() - t)
            return d

        wait = not self.background
        how = []
        # with cells_per_frame, a prior whose cells found nothing last time yields to retrieval
        if position is not None and not (self.cells_per_frame and self._prior_failed):
            run(self.cells_near(position)[:self.cells_per_query], wait)
            how.append("prior")
        self._prior_failed = bool(how) and not any(r.ok for _, r in results)
        if not any(r.ok for _, r in results) and len(results) < cap:
            desc = describe()
            allowed = [n for n in self._names
                       if n not in tried and n not in skipped and n not in self.broken]
            chosen = [n for n, _ in self.retrieval.top_cells(desc, self.cells_per_query, allowed)]
            run(chosen, wait)
            how.append("retrieval")
        if skipped and not any(r.ok for _, r in results) and len(results) < cap:
            # the chosen cells are loading: the loaded ones retrieval ranks best meanwhile
            # (retrieval ran: results stayed below the cap)
            loaded = [n for n in self._loader.loaded() if n not in tried]
            if loaded:
                run([n for n, _ in self.retrieval.top_cells(desc, self.cells_per_query, loaded)],
                    True)
            elif not results:  # nothing loaded yet at all: the first query waits for one
                run(skipped[:1], True)
                skipped = skipped[1:]
        if self.background:
            if desc is None and not any(r.ok for _, r in results):
                desc = describe()  # where the next frame's retrieval will look
            self._prefetch(skipped, results, position, desc)
        with self._lock:
            self.by_prior += "prior" in how
            self.by_retrieval += "retrieval" in how
            self.answered_while_loading += bool(skipped)
        total = 1e3 * (time.perf_counter() - t0)
        if not results:
            return SiteResult(False, None, 0, None, total, timings, -1, cell="",
                              cells_tried=tuple(tried), chosen_by="+".join(how),
                              cells_loading=tuple(skipped))
        cell, best = max(results, key=lambda nr: (nr[1].ok, nr[1].inliers))
        if best.ok:
            with self._lock:
                self.active_cell = cell
        return SiteResult(best.ok, best.pose, best.inliers, best.covariance, total,
                          {**best.timings, **timings}, best.head,
                          to_image_pixels(best.inlier_px, image.shape[:2],
                                          model_hw[cell]),
                          cell=cell, cells_tried=tuple(tried), chosen_by="+".join(how),
                          cells_loading=tuple(skipped))

    def _prefetch(self, skipped, results, position, desc) -> None:
        """Ask the loader for what the next queries will want, most wanted first (the loader
        keeps at most max_loaded_cells): after a confident pose its cell and the cells around
        it; else the chosen cells still loading and the cells around the prior; then
        retrieval's next candidates."""
        ok = [(n, r) for n, r in results if r.ok and r.pose is not None]
        wanted: list[str] = []
        if ok:
            cell, best = max(ok, key=lambda nr: nr[1].inliers)
            wanted += [cell, *self.cells_near(best.pose[:3, 3])]
        else:
            wanted += list(skipped)
            if self._prior_failed and desc is not None:  # the next frame goes to retrieval
                wanted += [n for n, _ in self.retrieval.top_cells(desc, self.cells_per_query,
                                                                  self._names)]
            if position is not None:
                wanted += self.cells_near(position)
        if desc is not None:
            wanted += [n for n, _ in self.retrieval.top_cells(desc, self.max_loaded_cells,
                                                              self._names)]
        self._loader.request([n for n in dict.fromkeys(wanted) if n not in self.broken])


def _call(ref: weakref.WeakMethod, name: str):
    method = ref()
    if method is None:
        raise InputError("the site localizer was closed")
    return method(name)
