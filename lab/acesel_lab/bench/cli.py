"""acesel-bench: mapping time, map size, per-frame latency (encoder / head / RANSAC) and
accuracy, for sampling strategies x presets x seeds.

Two modes:
- single scene (default): one generated demo room (or --scene SCENE); per-frame latency
  split encoder / head / RANSAC; writes bench.csv and bench.md into --out.
- scene families (--families / --ensemble / --sigma-gamma): the sampling ablation on the
  generated families of acesel_lab.scenes.families at equal training budget (one preset for
  every run); aggregates over seeds (mean ± std) and writes bench.md, bench.csv (one row per
  run), bench_summary.csv, bench.png (and ensemble.png / sigma_gamma.png) into --out.
  Finished runs are kept in --out/runs/*.json and reused when rerun (unless --fresh), so an
  interrupted benchmark resumes where it stopped.

Figures go to docs/benchmarks.md together with the command line that produced them.
"""
from __future__ import annotations

import argparse
import sys

from acesel_ros.cli.common import run_main
from acesel_ros.core.config import QUICK_PRESET

SIGMAS = "0.1,0.2,0.3,0.4,0.5"
GAMMAS = "5,7"


def build_parser():
    p = argparse.ArgumentParser(prog="acesel-bench", description=__doc__.split("\n\n")[0])
    p.add_argument("--scene", default=None, help="ACE-layout SCENE (default: generate the demo room)")
    p.add_argument("--out", default="bench_out")
    p.add_argument("--strategies", default=None,
                   help="comma list (default: attention_edge,random; with --families: all four)")
    p.add_argument("--presets", "--preset", dest="presets", default=QUICK_PRESET,
                   help="comma list of presets (families mode: the first one, for every run)")
    p.add_argument("--seeds", default="0")
    p.add_argument("--scene-seed", type=int, default=7)
    p.add_argument("--train", type=int, default=None,
                   help="mapping frames (default 120; families: per family)")
    p.add_argument("--test", type=int, default=None, help="query frames (default 30; families: per family)")
    p.add_argument("--height", type=int, default=480)
    p.add_argument("--encoder", default=None)
    p.add_argument("--device", default="auto", choices=["auto", "cpu", "cuda"])
    p.add_argument("--no-depth", action="store_true", help="map RGB-only even if depth/ exists")
    p.add_argument("--latency-frames", type=int, default=10, help="640x480 frames timed per map")
    fam = p.add_argument_group("scene families (the sampling ablation)")
    fam.add_argument("--families", default=None,
                     help="comma list of scene families (room_plain,facade,large,lighting_occluders,building) "
                          "and real captures (fox,fern: read from --real-root, skipped with the "
                          "reason when absent)")
    fam.add_argument("--real-root", default=None, metavar="DIR",
                     help="folder of the real captures (default: $ACESEL_REAL_DATA, else "
                          "../shared/real beside the repository)")
    fam.add_argument("--ensemble", action="store_true", help="also K=4 heads vs K=1 on the `large` family")
    fam.add_argument("--ensemble-strategy", default="attention_edge")
    fam.add_argument("--sigma-gamma", default=None, metavar="FAMILY",
                     help="also the sigma x gamma table (attention_edge) on FAMILY")
    fam.add_argument("--sigmas", default=SIGMAS)
    fam.add_argument("--gammas", default=GAMMAS)
    fam.add_argument("--iterations", type=int, default=None,
                     help="override the preset's head iterations (smoke runs only; same for every run)")
    fam.add_argument("--buffer", type=int, default=None,
                     help="override the preset's buffer size (smoke runs only; same for every run)")
    fam.add_argument("--encoders", default=None, metavar="FILES",
                     help="also compare these encoder weight files (comma list) at equal mapping budget "
                          "on --encoder-families with --encoder-strategy")
    fam.add_argument("--encoder-families", default="room_plain,lighting_occluders")
    fam.add_argument("--encoder-strategy", default="attention_edge")
    fam.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                     help="change a MappingConfig field for every run (repeatable), e.g. "
                          "--set attention_iterations=300 or --set sampling.random_share=0.3: for "
                          "variants of the method at equal budget")
    fam.add_argument("--report-only", action="store_true",
                     help="train nothing: report the plan's finished runs (in --out/runs) and list the missing")
    fam.add_argument("--fresh", action="store_true", help="retrain runs already in --out/runs")
    fam.add_argument("--quiet", action="store_true", help="no per-run training progress bars")
    return p


def _main(argv) -> int:
    args = build_parser().parse_args(argv)
    if args.families or args.ensemble or args.sigma_gamma or args.encoders:
        from .families import families_mode

        return families_mode(args)
    from .single import single_scene

    return single_scene(args)


def main(argv=None) -> int:
    return run_main("acesel-bench", _main, argv)


if __name__ == "__main__":
    sys.exit(main())
