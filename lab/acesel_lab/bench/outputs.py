"""What a scene-families benchmark writes and prints: the Markdown report (bench.md), one CSV
row per run (bench.csv), the aggregates (bench_summary.csv), the bar and line plots, and the
summary lines (best strategy per family, K=4 vs K=1, the best sigma x gamma).
"""
from __future__ import annotations

from pathlib import Path

from acesel_ros.cli.common import settings
from acesel_ros.core.atomic import write_text_atomic

from ..scenes.families import FAMILIES, headline as headline_of
from ..scenes.real import REAL_CAPTURES
from . import report as rep
from .plan import smoke, split_list


def report(rows: list[dict], args, missing=()) -> tuple[str, list[dict]]:
    """The Markdown report and the aggregated rows of every experiment in `rows`."""
    pname = split_list(args.presets, "preset")[0]
    over, changed = smoke(args), settings(args)
    iters = f" with overrides {over} (a smoke run, not a benchmark)" if over else ""
    iters += f", changed for every run: {changed}" if changed else ""
    parts = [f"Preset `{pname}` for every run{iters}; seeds {args.seeds}; scene seed {args.scene_seed}; "
             f"mean ± std over seeds (`(+k ∞)`: k runs localized under half the queries)."]
    encoders = sorted({str(r["encoder_sha256"]) for r in rows if r.get("encoder_sha256")})
    if encoders:
        parts[0] += f" Encoder sha256 {', '.join(encoders)}…"
    aggs = rep.aggregate(rows)
    cols = ["localized_pct", "med_rot_deg", "med_trans_cm", "pct_5cm5deg", "pct_10cm10deg", "pct_50cm5deg",
            "map_s", "map_mb"]
    if any(r["family"] in REAL_CAPTURES for r in rows):  # capture units: the spread columns too
        cols[3:3] = ["med_trans_spread_pct", "pct_1spread_1deg"]
    headline = {f: headline_of(f) for f in dict.fromkeys(r["family"] for r in rows)}
    strat = [a for a in aggs if a["experiment"] == "strategies"]
    if strat:
        parts.append("### Sampling strategies at equal training budget\n\nBold: best of the family in its "
                     "headline threshold (" + ", ".join(f"{f}: {headline[f]}" for f in
                                                        dict.fromkeys(a["family"] for a in strat)) + ").\n\n"
                     + rep.group_table(strat, ["family", "strategy"], cols, headline, "family"))
    ens = [a for a in aggs if a["experiment"] == "ensemble"]
    if ens:
        parts.append(f"### Ensemble on `large` ({args.ensemble_strategy}): K heads\n\n"
                     + rep.group_table(ens, ["family", "heads"], cols))
    enc = [a for a in aggs if a["experiment"] == "encoders"]
    if enc:
        parts.append(f"### Encoders at equal mapping budget ({args.encoder_strategy})\n\n"
                     + rep.group_table(enc, ["family", "encoder"], cols, headline, "family"))
    sg = [a for a in aggs if a["experiment"] == "sigma_gamma"]
    if sg:
        fam = sg[0]["family"]
        m = headline[fam]
        parts.append(f"### sigma x gamma on `{fam}` (attention_edge)\n\n{rep.HEADERS[m]}:\n\n"
                     + rep.grid_table(sg, "sigma", "gamma", m) + "\n\nMedian translation error (cm):\n\n"
                     + rep.grid_table(sg, "sigma", "gamma", "med_trans_cm") + "\n\n"
                     + rep.group_table(sg, ["sigma", "gamma"], cols))
    if missing:
        parts.append(f"Not yet run ({len(missing)}; this report covers the finished runs only): "
                     + ", ".join(f"`{m}`" for m in missing))
    return "\n\n".join(parts) + "\n", aggs


def write_outputs(rows: list[dict], args, plots: bool, missing=()) -> tuple[str, list[str]]:
    """Write bench.md, bench.csv, bench_summary.csv (and with `plots` the PNGs): (md, PNG names)."""
    out = Path(args.out)
    md, aggs = report(rows, args, missing)
    write_text_atomic(out / "bench.csv", rep.csv_text(rows))
    write_text_atomic(out / "bench_summary.csv", rep.csv_text(aggs))
    write_text_atomic(out / "bench.md", md)
    pngs = []
    if plots:
        strat = [a for a in aggs if a["experiment"] == "strategies"]
        if strat:
            rep.bar_plot(strat, out / "bench.png", "family", "strategy",
                         title="sampling strategies (mean ± std over seeds)")
            pngs.append("bench.png")
        ens = [a for a in aggs if a["experiment"] == "ensemble"]
        if ens:
            rep.bar_plot(ens, out / "ensemble.png", "family", "heads", title="ensemble on large")
            pngs.append("ensemble.png")
        enc = [a for a in aggs if a["experiment"] == "encoders"]
        if enc:
            rep.bar_plot(enc, out / "encoders.png", "family", "encoder", title="encoders (mean ± std over seeds)")
            pngs.append("encoders.png")
        sg = [a for a in aggs if a["experiment"] == "sigma_gamma"]
        if sg:
            rep.line_plot(sg, out / "sigma_gamma.png", "sigma", "gamma",
                          ["med_trans_cm", "pct_5cm5deg", "pct_10cm10deg", "pct_50cm5deg"],
                          title=f"sigma x gamma on {sg[0]['family']} (attention_edge)")
            pngs.append("sigma_gamma.png")
    return md, pngs


def summary_lines(rows: list[dict]) -> list[str]:
    """Per family: the best strategy by its headline metric and attention_edge vs random;
    K=4 vs K=1 on `large`; the best (sigma, gamma)."""
    lines = []
    every = rep.aggregate(rows)
    aggs = [a for a in every if a["experiment"] == "strategies"]
    for fam in dict.fromkeys(a["family"] for a in aggs):
        m = headline_of(fam)
        block = [a for a in aggs if a["family"] == fam]
        best = rep.best_by(block, m)
        text = (f"{fam}: best {best['strategy']} ({m} {rep.cell(best, m)})" if best
                else f"{fam}: no single best in {m}")
        by = {a["strategy"]: a for a in block}
        if "attention_edge" in by and "random" in by:
            text += (f"; attention_edge {rep.cell(by['attention_edge'], m)} vs random "
                     f"{rep.cell(by['random'], m)}")
        lines.append(text)
    ens = {a["heads"]: a for a in every if a["experiment"] == "ensemble"}
    if ens:
        m = FAMILIES["large"].headline
        lines.append("ensemble on large: " + " vs ".join(f"K={k} {m} {rep.cell(a, m)}, median "
                                                          f"{rep.cell(a, 'med_trans_cm')} cm"
                                                          for k, a in sorted(ens.items(), reverse=True)))
    enc = [a for a in every if a["experiment"] == "encoders"]
    for fam in dict.fromkeys(a["family"] for a in enc):
        m = headline_of(fam)
        lines.append(f"encoders on {fam} ({m}): " + ", ".join(f"{a['encoder']} {rep.cell(a, m)}"
                                                            for a in enc if a["family"] == fam))
    sg = [a for a in every if a["experiment"] == "sigma_gamma"]
    if sg:
        m = headline_of(sg[0]["family"])
        best = rep.best_by(sg, m)
        lines.append(f"sigma x gamma on {sg[0]['family']}: " +
                     (f"best sigma {best['sigma']:g}, gamma {best['gamma']:g} ({m} {rep.cell(best, m)})"
                      if best else f"no single best in {m}"))
    return lines
