"""How a site is served: the limits of site/localizer.SiteLocalizer, with their defaults.

The one place these defaults are written: the node's site_* parameters (ros/node_config.py,
config/localizer.yaml), SiteLocalizer's constructor and the lab's site benchmark take them from
here. Imports nothing heavy (no torch, no faiss), so the node's configuration reads it anywhere.
"""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class SiteOptions:
    """`max_loaded_cells`: most cell maps held in memory at once (least recently used freed);
    `cells_per_query`: most cells one query runs; `prior_margin_m`: metres a cell's mapping
    cameras' bounds grow by when the prior is matched to cells; `stop_inliers`: the inliers of
    a pose that ends a query before the other chosen cells run; `cells_per_frame`: most cells
    one of the node's queries runs in all (0: no limit beyond cells_per_query per step, as
    SiteLocalizer does by default for the commands): where they find no pose, the next frame
    goes on with retrieval, so that no frame costs more than this many cells; `cell_heads`: a
    cell whose scene memory finds no pose also runs its heads (off: in the site measured, a
    cell's heads found no right pose that its memory had missed, but gave wrong confident ones,
    and a failing cell cost twice a localizing one; docs/experiments.md, "A site cell's heads")."""
    max_loaded_cells: int = 4
    cells_per_query: int = 2
    prior_margin_m: float = 1.0
    stop_inliers: int = 200
    cells_per_frame: int = 1
    cell_heads: bool = False
