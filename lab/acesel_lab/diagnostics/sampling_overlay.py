"""Draw the sampling overlay (which cells random / attention / edge / attention_edge would put
in the buffer) for a map that is already trained, with the attention network stored in it,
on mapping images of its scene: a plain, a typical and a textured view (by edge density).

    python -m acesel_lab.diagnostics.sampling_overlay MAP SCENE [--encoder WEIGHTS] \
        [--out overlay.png]

Used for the overlays of docs/benchmarks.md (sampling ablation): no retraining, the exact
attention the benchmark run used.
"""
from __future__ import annotations

import argparse
import sys

from acesel_ros.cli.common import run_main
from acesel_ros.core.config import SamplingConfig
from acesel_ros.core.encoder import load_encoder
from acesel_ros.core.mapcheck import check_map
from acesel_ros.core.maplayout import build_attention
from acesel_ros.core.plots import overlay_frames, sampling_overlays
from acesel_ros.core.prepared import prepare
from acesel_ros.data.ace_layout import read_ace_folder


def _main(argv) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("map")
    p.add_argument("scene", help="ACE-layout scene folder (its train/ split is drawn)")
    p.add_argument("--encoder", default=None)
    p.add_argument("--out", default="sampling_overlay.png")
    args = p.parse_args(argv)
    encoder, sha = load_encoder(args.encoder, "cpu")
    checked = check_map(args.map, sha)
    att = build_attention(checked.tensors)
    cfg = checked.metadata["config"]
    conf = argparse.Namespace(sampling=SamplingConfig(**cfg["sampling"]))  # what the two calls read
    frames = [prepare(f, checked.info.image_height, use_depth=False)
              for f in read_ace_folder(args.scene, "train")]
    picks = overlay_frames(frames, conf)
    sampling_overlays(picks, encoder, att, conf, "cpu", args.out)
    print(f"wrote {args.out} ({len(picks)} images; attention {'from the map' if att else 'none in map'})")
    return 0


def main(argv=None) -> int:
    return run_main("sampling_overlay", _main, argv)


if __name__ == "__main__":
    sys.exit(main())
