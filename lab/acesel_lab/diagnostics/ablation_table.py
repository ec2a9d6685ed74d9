"""The sampling ablation's table, paired by seed, from minutes_curve's or memory_choice's
finished runs.

    python -m acesel_lab.diagnostics.ablation_table --runs runs/ablation/rgb/runs [--runs ...] \
        --out runs/ablation/report [--reference attention_edge]
    python -m acesel_lab.diagnostics.ablation_table --memory-runs former=runs/mc/former/runs \
        --memory-runs default=runs/mc/new/runs ... --out runs/mc/report --reference "default, frames"

`--runs`: every OUT/runs/*.json that minutes_curve wrote for methods named after their strategy
(`--method STRATEGY=budget,sampling=STRATEGY,seed=N`). `--memory-runs LABEL=DIR`: memory_choice's
OUT/runs/*.json, one configuration per buffer (LABEL, one memory_choice run with its --sampling
or --set) and memory selection ("LABEL, SELECTION"), at the map's own memory size (`--rows`).
Per input and configuration: the seeds done,
the mean and the range (lowest-highest) of the share within 5 cm / 5 deg and 10 cm / 5 deg (real
captures: 1 % / 2 % of the camera spread), the median of the per-map medians, the mean head
iterations and the mean memory label counts (depth / triangulated / head); then each strategy
against the reference, paired by seed (only seeds both have): the mean difference and its
range; then each configuration's mean over the inputs that every configuration has. A real
capture's folds (`NAME_everyN_atK`) count as one input, their queries pooled. Writes
ablation.md and ablation.png (within 10 cm per configuration, a point per seed).
"""
from __future__ import annotations

import argparse
import json
import re
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np

from acesel_ros.cli.common import run_main
from acesel_ros.core.atomic import write_text_atomic
from acesel_ros.core.config import STRATEGIES
from acesel_ros.core.plots import save_figure

from ..bench.report import markdown
from ..scenes.real import fold_of

LABELS = ("depth", "triangulated", "head")  # a memory's rows by where their coordinates came from


def _input_name(scene: str, rgb_only: bool) -> str:
    return scene + (" RGB-only" if rgb_only else "")


def seed_of(row: dict) -> int:
    m = re.search(r"(?:^|,)seed=(\d+)", row.get("settings", ""))
    return int(m.group(1)) if m else 0


def load_rows(folders: list[Path]) -> list[dict]:
    rows = []
    for folder in folders:
        for path in sorted(folder.glob("*.json")):
            row = json.loads(path.read_text())
            if row.get("curve") in STRATEGIES:
                row["seed"] = seed_of(row)
                row["input"] = _input_name(row["scene"], row.get("rgb_only"))
                rows.append(row)
    return rows


def load_memory_rows(specs: list[tuple[str, Path]], rows_at: int,
                     selections: list[str] | None = None) -> list[dict]:
    """memory_choice's cached scores as ablation rows: `curve` "LABEL, SELECTION" per buffer
    LABEL, only the memories of `rows_at` rows (and of `selections`, when given). Rows written
    before memory_choice recorded `metric` and `rgb_only` are of generated, metric scenes, and
    RGB-only where their file's name says `__rgb`."""
    rows = []
    for label, folder in specs:
        for path in sorted(folder.glob("*.json")):
            for r in json.loads(path.read_text()):
                if r["rows"] != rows_at or (selections and r["selection"] not in selections):
                    continue
                rgb = r.get("rgb_only", "__rgb" in path.name)
                rows.append({**r, "curve": f"{label}, {r['selection']}", "metric": r.get("metric", True),
                             "rgb_only": rgb, "input": _input_name(r["scene"], rgb),
                             "memory_labels": {k: r[k] for k in LABELS}})
    return rows


def pool_folds(rows: list[dict]) -> list[dict]:
    """A real capture's cross-validation folds (scenes `NAME_everyN_atK`, as
    acesel_lab.scenes.real names them) as one input per configuration and seed, "NAME, N
    folds": the shares weighted by each fold's queries, the median of the folds' medians, the
    mean iterations and memory labels. A configuration and seed missing one of the N folds is
    left out, and said so on stderr. Other rows pass unchanged."""
    groups, out = defaultdict(dict), []
    for r in rows:
        fold = fold_of(r["scene"])
        if fold:
            key = (fold.capture, fold.every, r["curve"], r["seed"], r["rgb_only"])
            groups[key][fold.offset] = r
        else:
            out.append(r)
    for (capture, every, curve, seed, rgb), by_offset in groups.items():
        if sorted(by_offset) != list(range(every)):
            print(f"{capture}, {curve}, seed {seed}: {len(by_offset)} of {every} folds, left out",
                  file=sys.stderr)
            continue
        rs = list(by_offset.values())
        w = np.array([r.get("frames_test", 1) for r in rs], float)
        pooled = {k: float(np.dot(w, [r[k] for r in rs]) / w.sum())
                  for k in ("pct_5cm5deg", "pct_10cm5deg")}
        pooled.update({k: float(np.median([r[k] for r in rs])) for k in ("med_cm", "med_pct_spread")
                       if all(k in r for r in rs)})
        labels = [r.get("memory_labels") or {} for r in rs]
        scene = f"{capture}, {every} folds"
        out.append({**rs[0], **pooled, "scene": scene, "frames_test": int(w.sum()),
                    "input": _input_name(scene, rgb),
                    "iterations": float(np.mean([r["iterations"] for r in rs])),
                    "memory_labels": {k: float(np.mean([lb.get(k, 0) for lb in labels]))
                                      for k in LABELS}})
    return out


def _span(values) -> str:
    v = np.asarray(values, float)
    return f"{v.mean():.1f} ({v.min():.0f}-{v.max():.0f})"


def curves_of(rows: list[dict]) -> list[str]:
    """The configurations in order: the strategies first, then as they come."""
    seen = list(dict.fromkeys(r["curve"] for r in rows))
    return [c for c in STRATEGIES if c in seen] + [c for c in seen if c not in STRATEGIES]


def tables(rows: list[dict], reference: str) -> str:
    by = defaultdict(dict)
    for r in rows:
        by[(r["input"], r["curve"])][r["seed"]] = r
    inputs = list(dict.fromkeys(r["input"] for r in rows))
    curves = curves_of(rows)
    head = ["input", "sampling", "seeds", "within 5 cm (1 %)", "within 10 cm (2 %)", "median",
            "iterations", "memory labels depth / tri / head"]
    body, paired = [], []
    for inp in inputs:
        for st in curves:
            runs = by.get((inp, st))
            if not runs:
                continue
            rs = [runs[s] for s in sorted(runs)]
            labels = [r.get("memory_labels") or {} for r in rs]
            mem = " / ".join(f"{np.mean([lb.get(k, 0) for lb in labels]):.0f}"
                             for k in LABELS)
            med = np.median([r["med_cm"] if r["metric"] else r["med_pct_spread"] for r in rs])
            body.append([inp, st, ",".join(str(s) for s in sorted(runs)),
                         _span([r["pct_5cm5deg"] for r in rs]),
                         _span([r["pct_10cm5deg"] for r in rs]),
                         f"{med:.2f} {'cm' if rs[0]['metric'] else '%'}",
                         f"{np.mean([r['iterations'] for r in rs]):.0f}", mem])
            ref = by.get((inp, reference), {})
            common = sorted(set(runs) & set(ref))
            if st != reference and common:
                d5 = [runs[s]["pct_5cm5deg"] - ref[s]["pct_5cm5deg"] for s in common]
                d10 = [runs[s]["pct_10cm5deg"] - ref[s]["pct_10cm5deg"] for s in common]
                paired.append([inp, st, ",".join(map(str, common)),
                               f"{np.mean(d5):+.1f} ({min(d5):+.0f} to {max(d5):+.0f})",
                               f"{np.mean(d10):+.1f} ({min(d10):+.0f} to {max(d10):+.0f})"])
    out = markdown(head, body)
    if paired:
        out += "\n\n" + markdown(["input", f"sampling against {reference}", "seeds",
                                  "within 5 cm, points", "within 10 cm, points"], paired)
    seeds = {i: set.intersection(*(set(by.get((i, c), {})) for c in curves)) for i in inputs}
    common = [i for i in inputs if seeds[i]]
    if len(common) > 1:  # each input's seeds that every configuration has, then over the inputs
        def mean(c, key):
            return np.mean([np.mean([by[(i, c)][s][key] for s in seeds[i]]) for i in common])
        body = [[c, f"{mean(c, 'pct_5cm5deg'):.1f}", f"{mean(c, 'pct_10cm5deg'):.1f}"] for c in curves]
        out += "\n\n" + markdown([f"sampling, mean over {len(common)} inputs", "within 5 cm (1 %)",
                                   "within 10 cm (2 %)"], body)
    return out + "\n"


def plot(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    inputs = list(dict.fromkeys(r["input"] for r in rows))
    curves = curves_of(rows)
    fig, axes = plt.subplots(1, len(inputs), figsize=(3.6 * len(inputs), 3.2), squeeze=False)
    for ax, inp in zip(axes[0], inputs):
        for i, st in enumerate(curves):
            ys = [r["pct_10cm5deg"] for r in rows if r["input"] == inp and r["curve"] == st]
            ax.plot([i] * len(ys), ys, "o", alpha=0.7)
            if ys:
                ax.plot([i - 0.2, i + 0.2], [np.mean(ys)] * 2, "k-")
        ax.set_xticks(range(len(curves)), [s.replace("_", "\n").replace(", ", "\n") for s in curves],
                      fontsize=6)
        ax.set_title(f"{inp}: within 10 cm (2 %)", fontsize=8)
        ax.set_ylabel("% of queries")
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)


def _main(argv) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--runs", action="append", default=[], type=Path,
                   help="a minutes_curve OUT/runs folder")
    p.add_argument("--memory-runs", action="append", default=[], metavar="LABEL=DIR",
                   help="a memory_choice OUT/runs folder, its buffer named LABEL")
    p.add_argument("--rows", type=int, default=50_000,
                   help="with --memory-runs: the memory size compared (the default's)")
    p.add_argument("--selections", default="",
                   help="with --memory-runs: a comma list of memory selections (default: all)")
    p.add_argument("--out", required=True, type=Path)
    p.add_argument("--reference", default="attention_edge",
                   help="a strategy, or with --memory-runs \"LABEL, SELECTION\"")
    args = p.parse_args(argv)
    specs = []
    for spec in args.memory_runs:
        label, eq, folder = spec.partition("=")
        if not eq or not label:
            p.error(f"--memory-runs {spec}: expected LABEL=DIR")
        specs.append((label, Path(folder)))
    rows = pool_folds(load_rows(args.runs) + load_memory_rows(
        specs, args.rows, [x for x in args.selections.split(",") if x]))
    if not rows:
        print("no finished runs under " + ", ".join(map(str, args.runs + [f for _, f in specs])))
        return 1
    if args.reference not in {r["curve"] for r in rows}:
        p.error(f"--reference {args.reference}: no such configuration among the runs")
    text = tables(rows, args.reference)
    args.out.mkdir(parents=True, exist_ok=True)
    write_text_atomic(args.out / "ablation.md", text)
    plot(rows, args.out / "ablation.png")
    print(text + f"report: {args.out / 'ablation.md'}, {args.out / 'ablation.png'}")
    return 0


def main(argv=None) -> int:
    return run_main("ablation_table", _main, argv)


if __name__ == "__main__":
    sys.exit(main())
