"""Which runs a scene-families benchmark does, and what every run changes from the preset.

A run is a dict: experiment, family, strategy, heads, sigma, gamma, preset, seed (and encoder
for the encoders experiment). `run_key` names it on disk; a configuration shared by two
experiments has one key, so it is trained once.
"""
from __future__ import annotations

from pathlib import Path

from acesel_ros.cli.common import settings
from acesel_ros.core.errors import InputError


def split_list(text: str, what: str, cast=str) -> list:
    """The items of a comma list given to option --`what`, each passed through `cast`."""
    try:
        items = [cast(s.strip()) for s in text.split(",") if s.strip()]
    except ValueError:
        raise InputError(f"--{what}: cannot parse {text!r}") from None
    if not items:
        raise InputError(f"--{what}: empty list")
    return items


def plan(args) -> list[dict]:
    """The runs to do: dicts with experiment, family, strategy, heads, sigma, gamma, preset, seed."""
    from acesel_ros.core.config import STRATEGIES, SamplingConfig

    from ..scenes.families import FAMILIES
    from ..scenes.real import REAL_CAPTURES

    presets = split_list(args.presets, "preset")
    if len(presets) > 1:
        raise InputError("--preset: the families benchmark runs one preset for every run (equal budget); "
                         f"got {', '.join(presets)}")
    pname = presets[0]
    seeds = split_list(args.seeds, "seeds", int)
    base = SamplingConfig(**settings(args).get("sampling", {}))  # --set sampling.sigma=... etc.
    runs = []

    def add(experiment, family, strategy, heads=1, sigma=base.sigma, gamma=base.gamma_px, encoder=None):
        if family not in FAMILIES and family not in REAL_CAPTURES:
            raise InputError(f"unknown scene family {family!r} (choose from "
                             f"{', '.join([*FAMILIES, *REAL_CAPTURES])})")
        if strategy not in STRATEGIES:
            raise InputError(f"--strategies: unknown strategy {strategy!r} "
                             f"(choose from {', '.join(STRATEGIES)})")
        for seed in seeds:
            run = {"experiment": experiment, "family": family, "strategy": strategy, "heads": heads,
                   "sigma": float(sigma), "gamma": float(gamma), "preset": pname, "seed": seed}
            if encoder:
                run["encoder"] = encoder
            runs.append(run)

    if args.families:
        for fam in split_list(args.families, "families"):
            for strat in split_list(args.strategies or ",".join(STRATEGIES), "strategies"):
                add("strategies", fam, strat)
    if args.ensemble:
        for k in (1, 4):
            add("ensemble", "large", args.ensemble_strategy, heads=k)
    if args.sigma_gamma:
        for g in split_list(args.gammas, "gammas", float):
            for s in split_list(args.sigmas, "sigmas", float):
                if not 0 < s <= 1 or g < 0:
                    raise InputError(f"--sigmas/--gammas: sigma must be in (0, 1], gamma >= 0 (got {s}, {g})")
                add("sigma_gamma", args.sigma_gamma, "attention_edge", sigma=s, gamma=g)
    if args.encoders:
        for enc in split_list(args.encoders, "encoders"):
            if not Path(enc).is_file():
                raise InputError(f"--encoders: {enc}: encoder weights file not found")
            for fam in split_list(args.encoder_families, "encoder-families"):
                add("encoders", fam, args.encoder_strategy, encoder=enc)
    return runs


def run_key(run: dict) -> str:
    """File-safe identity of a run; the experiment is not part of it, so a configuration
    shared by two experiments (e.g. K=1 on `large`) is trained once. A run with its own
    encoder (the encoders experiment) carries that file's name."""
    enc = f"_{Path(run['encoder']).stem}" if run.get("encoder") else ""
    return (f"{run['family']}_{run['strategy']}_k{run['heads']}_s{run['sigma']:g}_g{run['gamma']:g}"
            f"_{run['preset']}{enc}_seed{run['seed']}")


def smoke(args) -> dict:
    """Preset fields shrunk for every run (smoke runs): head iterations, buffer size."""
    out = {"max_iterations": args.iterations, "buffer_size": args.buffer}
    return {k: v for k, v in out.items() if v}


def overrides(args) -> dict:
    """Every field changed from the preset for every run: smoke shrinking and --set."""
    return {**smoke(args), **settings(args)}
