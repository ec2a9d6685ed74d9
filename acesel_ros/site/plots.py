"""The partition PNG: the cells and the camera positions seen from above, one panel per floor;
written atomically with matplotlib's Agg backend (core/plots.py)."""
from __future__ import annotations

import numpy as np

from ..core.plots import save_figure
from .partition import Partition

MAX_PANELS = 12  # floors drawn (the lowest ones)


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def partition_plot(positions: np.ndarray, part: Partition, path, status: dict | None = None) -> None:
    """Top view of `positions` (N x 3) in the partition's horizontal axes: each cell's own frames
    in its colour, its overlap frames as rings, its bounds as a rectangle labelled with its name
    (and its status from `status`, name -> "done" / "failed" / ...); one panel per floor."""
    plt = _plt()
    uv = np.asarray(positions, dtype=np.float64) @ part.axes.T
    floors = sorted({c.floor for c in part.cells})[:MAX_PANELS]
    cols = min(3, len(floors))
    rows = (len(floors) + cols - 1) // cols
    fig, axs = plt.subplots(rows, cols, figsize=(5.5 * cols, 5 * rows), squeeze=False)
    colours = plt.get_cmap("tab10")
    for ax, f in zip(axs.flat, floors):
        for j, cell in enumerate(c for c in part.cells if c.floor == f):
            colour = colours(j % 10)
            own = uv[cell.core]
            extra = uv[np.setdiff1d(cell.frames, cell.core)]
            ax.scatter(own[:, 0], own[:, 1], s=8, color=colour)
            if len(extra):
                ax.scatter(extra[:, 0], extra[:, 1], s=30, facecolors="none", edgecolors=colour,
                           linewidths=0.8)
            lo, hi = uv[cell.frames].min(0), uv[cell.frames].max(0)
            ax.add_patch(plt.Rectangle(lo, *(hi - lo), fill=False, ls="--", lw=0.8, color=colour))
            mid = own.mean(0)
            label = cell.name + (f" ({status[cell.name]})" if status and cell.name in status else "")
            ax.annotate(label, mid, ha="center", va="center", fontsize=8, weight="bold")
        ax.set_title(f"floor {f}: {sum(c.floor == f for c in part.cells)} cells, "
                     f"{int((part.floor_of_frame == f).sum())} frames")
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("m")
        ax.grid(alpha=0.3)
    for ax in list(axs.flat)[len(floors):]:
        ax.axis("off")
    fig.suptitle(f"{len(part.cells)} cells (dots: a cell's own frames, rings: its overlap)")
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)
