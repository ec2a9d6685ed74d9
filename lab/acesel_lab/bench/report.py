"""Reporting for acesel-bench: aggregate runs over seeds (mean ± std), Markdown tables, CSV
text and bar / line plots. Pure functions of row dicts, so they are tested on fake rows.

A run row holds the keys of GROUP (what was run) plus `seed` and the METRICS columns.
Non-finite values (a median error is infinite when under half the queries localize) are left
out of mean and std and counted in `<metric>_ninf`.
"""
from __future__ import annotations

import csv
import io
import math

import numpy as np

from acesel_ros.core.plots import save_figure

GROUP = ("experiment", "family", "strategy", "heads", "sigma", "gamma", "preset", "encoder")
# (column, header, decimals)
METRICS = [("localized_pct", "localized %", 1), ("med_rot_deg", "median rot (deg)", 2),
           ("med_trans_cm", "median trans (cm)", 1), ("pct_5cm5deg", "5 cm / 5° %", 1),
           ("pct_10cm10deg", "10 cm / 10° %", 1), ("pct_50cm5deg", "50 cm / 5° %", 1),
           ("pct_500cm10deg", "5 m / 10° %", 1), ("med_trans_spread_pct", "median trans (% spread)", 2),
           ("pct_1spread_1deg", "1 % spread / 1° %", 1), ("map_s", "mapping (s)", 0),
           ("map_mb", "map (MB)", 2), ("buffer", "buffer", 0), ("query_ms", "query (ms)", 0)]
PLOT_METRICS = ["med_rot_deg", "med_trans_cm", "pct_10cm10deg", "pct_50cm5deg", "map_s", "map_mb"]
HEADERS = {m: h for m, h, _ in METRICS}
_DECIMALS = {m: d for m, _, d in METRICS}


def _finite(v) -> bool:
    try:
        return math.isfinite(float(v))
    except (TypeError, ValueError):
        return False


def aggregate(rows: list[dict], group=GROUP, metrics=None) -> list[dict]:
    """One dict per distinct `group` key (first-seen order): the keys, `n` (runs), `seeds`,
    and per metric `<m>_mean`, `<m>_std` (sample std, 0 for one run), `<m>_ninf`."""
    metrics = metrics or [m for m, _, _ in METRICS]
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        groups.setdefault(tuple(r.get(k) for k in group), []).append(r)
    out = []
    for key, rs in groups.items():
        agg = dict(zip(group, key))
        agg["n"] = len(rs)
        agg["seeds"] = " ".join(str(r.get("seed")) for r in rs)
        for m in metrics:
            vals = [float(r[m]) for r in rs if m in r and _finite(r[m])]
            agg[f"{m}_mean"] = float(np.mean(vals)) if vals else math.inf
            agg[f"{m}_std"] = float(np.std(vals, ddof=1)) if len(vals) > 1 else 0.0
            agg[f"{m}_ninf"] = sum(1 for r in rs if m in r and not _finite(r[m]))
        out.append(agg)
    return out


def cell(agg: dict, metric: str, decimals: int | None = None) -> str:
    """'mean ± std' ('mean' for one run); '∞' when no run was finite; '(+k ∞)' when k were not."""
    d = _DECIMALS.get(metric, 2) if decimals is None else decimals
    mean, std, ninf = agg[f"{metric}_mean"], agg[f"{metric}_std"], agg[f"{metric}_ninf"]
    if not _finite(mean):
        return "∞"
    text = f"{mean:.{d}f}" + (f" ± {std:.{d}f}" if agg["n"] - ninf > 1 else "")
    return text + (f" (+{ninf} ∞)" if ninf else "")


def markdown(header: list[str], body: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + " --- |" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in body]
    return "\n".join(lines)


def best_by(aggs: list[dict], metric: str, higher: bool = True) -> dict | None:
    """The aggregate with the strictly best finite mean of `metric` (None if none is finite
    or the best value is shared, e.g. every strategy at 0 %)."""
    ok = [a for a in aggs if _finite(a[f"{metric}_mean"])]
    if not ok:
        return None
    best = (max if higher else min)(ok, key=lambda a: a[f"{metric}_mean"])
    if sum(1 for a in ok if a[f"{metric}_mean"] == best[f"{metric}_mean"]) > 1:
        return None
    return best


def group_table(aggs: list[dict], label_keys: list[str], metrics: list[str],
                bold_metric: dict | None = None, bold_by: str | None = None) -> str:
    """A table with one row per aggregate: its label columns, then `metrics` as mean ± std.
    With `bold_by` (a label key, e.g. family) and `bold_metric` ({value of bold_by: metric}),
    the best row of each such block is bold in that metric's column."""
    best_ids = set()
    if bold_by and bold_metric:
        for value in dict.fromkeys(a[bold_by] for a in aggs):
            m = bold_metric.get(value)
            b = best_by([a for a in aggs if a[bold_by] == value], m) if m else None
            if b is not None:
                best_ids.add((id(b), m))
    header = [k for k in label_keys] + [HEADERS.get(m, m) for m in metrics] + ["runs"]
    body = []
    for a in aggs:
        row = [str(a[k]) for k in label_keys]
        for m in metrics:
            c = cell(a, m)
            row.append(f"**{c}**" if (id(a), m) in best_ids else c)
        row.append(str(a["n"]))
        body.append(row)
    return markdown(header, body)


def grid_table(aggs: list[dict], row_key: str, col_key: str, metric: str) -> str:
    """A row_key x col_key grid of one metric (mean ± std), e.g. sigma x gamma."""
    rows = sorted(dict.fromkeys(a[row_key] for a in aggs))
    cols = sorted(dict.fromkeys(a[col_key] for a in aggs))
    at = {(a[row_key], a[col_key]): a for a in aggs}
    header = [f"{row_key} \\ {col_key}"] + [str(c) for c in cols]
    body = [[str(r)] + [cell(at[(r, c)], metric) if (r, c) in at else "" for c in cols] for r in rows]
    return markdown(header, body)


def csv_text(rows: list[dict], keys: list[str] | None = None) -> str:
    keys = keys or list(dict.fromkeys(k for r in rows for k in r))
    buf = io.StringIO()
    w = csv.DictWriter(buf, keys, extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    w.writerows(rows)
    return buf.getvalue()


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def bar_plot(aggs: list[dict], path, x_key: str = "family", series_key: str = "strategy",
             metrics: list[str] | None = None, title: str = "") -> None:
    """Grouped bars: one panel per metric, groups along x_key, one bar per series_key value,
    error bars = std over seeds. A group whose mean is not finite shows '∞' instead of a bar."""
    plt = _plt()
    metrics = metrics or PLOT_METRICS
    xs = list(dict.fromkeys(a[x_key] for a in aggs))
    series = list(dict.fromkeys(a[series_key] for a in aggs))
    at = {(a[x_key], a[series_key]): a for a in aggs}
    ncol = 3
    nrow = math.ceil(len(metrics) / ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(5 * ncol, 3.6 * nrow), squeeze=False)
    width = 0.8 / max(1, len(series))
    for ax, m in zip(axes.ravel(), metrics):
        ax.set_xlim(-0.6, len(xs) - 0.4)
        for j, s in enumerate(series):
            for i, x in enumerate(xs):
                a = at.get((x, s))
                if a is None:
                    continue
                pos = i - 0.4 + width * (j + 0.5)
                mean, std = a[f"{m}_mean"], a[f"{m}_std"]
                if _finite(mean):
                    ax.bar(pos, mean, width, yerr=std, color=f"C{j}", capsize=2)
                else:
                    ax.text(pos, 0, "∞", ha="center", va="bottom", color=f"C{j}")
        ax.set_xticks(range(len(xs)))
        ax.set_xticklabels([str(x) for x in xs], rotation=15)
        ax.set_title(HEADERS.get(m, m))
    for ax in axes.ravel()[len(metrics):]:
        ax.axis("off")
    from matplotlib.patches import Patch

    fig.legend([Patch(color=f"C{j}") for j in range(len(series))], [str(s) for s in series],
               loc="center right", title=series_key)
    if title:
        fig.suptitle(title)
    fig.tight_layout(rect=(0, 0, 0.9, 1))
    save_figure(fig, path)
    plt.close(fig)


def line_plot(aggs: list[dict], path, x_key: str, series_key: str, metrics: list[str],
              title: str = "") -> None:
    """One panel per metric: metric (mean ± std) against x_key, one line per series_key value."""
    plt = _plt()
    fig, axes = plt.subplots(1, len(metrics), figsize=(5 * len(metrics), 3.6), squeeze=False)
    for ax, m in zip(axes[0], metrics):
        for j, s in enumerate(dict.fromkeys(a[series_key] for a in aggs)):
            pts = sorted((a[x_key], a[f"{m}_mean"], a[f"{m}_std"]) for a in aggs
                         if a[series_key] == s and _finite(a[f"{m}_mean"]))
            if pts:
                x, y, e = map(np.array, zip(*pts))
                ax.errorbar(x, y, yerr=e, marker="o", capsize=2, color=f"C{j}", label=f"{series_key}={s}")
        ax.set(title=HEADERS.get(m, m), xlabel=x_key)
        if ax.get_legend_handles_labels()[0]:
            ax.legend()
        else:
            ax.text(0.5, 0.5, "∞ (under half localized)", ha="center", transform=ax.transAxes)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)
