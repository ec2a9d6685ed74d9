"""The sampling ablation's table, paired by seed, from minutes_curve's finished runs.

    python -m acesel_lab.diagnostics.ablation_table --runs runs/ablation/rgb/runs [--runs ...] \
        --out runs/ablation/report [--reference attention_edge]

Reads every OUT/runs/*.json that minutes_curve wrote for methods named after their strategy
(`--method STRATEGY=budget,sampling=STRATEGY,seed=N`). Per input and strategy: the seeds done,
the mean and the range (lowest-highest) of the share within 5 cm / 5 deg and 10 cm / 5 deg (real
captures: 1 % / 2 % of the camera spread), the median of the per-map medians, the mean head
iterations and the mean memory label counts (depth / triangulated / head); then each strategy
against the reference, paired by seed (only seeds both have): the mean difference and its
range. Writes ablation.md and ablation.png (within 10 cm per strategy, a point per seed).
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
                row["input"] = row["scene"] + (" RGB-only" if row.get("rgb_only") else "")
                rows.append(row)
    return rows


def _span(values) -> str:
    v = np.asarray(values, float)
    return f"{v.mean():.1f} ({v.min():.0f}-{v.max():.0f})"


def tables(rows: list[dict], reference: str) -> str:
    by = defaultdict(dict)
    for r in rows:
        by[(r["input"], r["curve"])][r["seed"]] = r
    inputs = list(dict.fromkeys(r["input"] for r in rows))
    head = ["input", "sampling", "seeds", "within 5 cm (1 %)", "within 10 cm (2 %)", "median",
            "iterations", "memory labels depth / tri / head"]
    body, paired = [], []
    for inp in inputs:
        for st in STRATEGIES:
            runs = by.get((inp, st))
            if not runs:
                continue
            rs = [runs[s] for s in sorted(runs)]
            labels = [r.get("memory_labels") or {} for r in rs]
            mem = " / ".join(f"{np.mean([lb.get(k, 0) for lb in labels]):.0f}"
                             for k in ("depth", "triangulated", "head"))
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
    return out + "\n"


def plot(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    inputs = list(dict.fromkeys(r["input"] for r in rows))
    fig, axes = plt.subplots(1, len(inputs), figsize=(3.6 * len(inputs), 3.2), squeeze=False)
    for ax, inp in zip(axes[0], inputs):
        for i, st in enumerate(STRATEGIES):
            ys = [r["pct_10cm5deg"] for r in rows if r["input"] == inp and r["curve"] == st]
            ax.plot([i] * len(ys), ys, "o", alpha=0.7)
            if ys:
                ax.plot([i - 0.2, i + 0.2], [np.mean(ys)] * 2, "k-")
        ax.set_xticks(range(len(STRATEGIES)), [s.replace("_", "\n") for s in STRATEGIES],
                      fontsize=7)
        ax.set_title(f"{inp}: within 10 cm (2 %)", fontsize=8)
        ax.set_ylabel("% of queries")
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)


def _main(argv) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--runs", action="append", required=True, type=Path,
                   help="a minutes_curve OUT/runs folder")
    p.add_argument("--out", required=True, type=Path)
    p.add_argument("--reference", default="attention_edge", choices=STRATEGIES)
    args = p.parse_args(argv)
    rows = load_rows(args.runs)
    if not rows:
        print("no finished runs named after a strategy under " +
              ", ".join(map(str, args.runs)))
        return 1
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
