"""Command-line flags shared by the sweep scripts in ``experiments/``."""

from __future__ import annotations

import argparse
import dataclasses
import pathlib
from collections.abc import Mapping
from typing import Any


def sweep_parser(description: str, sizes: Mapping[str, Mapping[str, Any]]):
    """An ``ArgumentParser`` with the flags every sweep script takes.

    ``--size`` picks a preset from ``sizes``; every other flag left unset falls
    back to that preset (see :func:`pick`).
    """
    p = argparse.ArgumentParser(description=description)
    p.add_argument("--size", choices=sorted(sizes), default="small")
    p.add_argument("--seeds", type=int, help="runs per setting")
    p.add_argument("--constants", nargs="*", help="constant step-sizes, e.g. 1e-2")
    p.add_argument("--no-fixed-point", action="store_true")
    p.add_argument("--comp-steps", type=int, help="replay steps per env step")
    p.add_argument("--chunk-steps", type=int, help="env steps per checkpoint")
    p.add_argument("--out", default=None, help="results folder")
    p.add_argument("--ckpt-dir", default=None, help="checkpoint folder")
    p.add_argument(
        "--no-resume", action="store_true", help="refuse to start if checkpoints exist"
    )
    p.add_argument("--seed", type=int, default=0, help="base PRNG seed")
    add_build_flags(p)
    bar = p.add_mutually_exclusive_group()
    bar.add_argument("--no-progress", action="store_true")
    bar.add_argument(
        "--progress",
        action="store_true",
        help="draw the bar even when stderr is no terminal (logs of remote runs)",
    )
    return p


def pick(args: argparse.Namespace, size: Mapping[str, Any], name: str) -> Any:
    """The flag ``name`` if given, else the size preset's value."""
    value = getattr(args, name)
    return size[name] if value is None else value


def add_build_flags(p: argparse.ArgumentParser) -> None:
    """``--gradient-from``, ``--contraction``, ``--replay-unroll``: the replay build."""
    p.add_argument(
        "--gradient-from",
        choices=("auto", "sample", "window", "explicit"),
        help="how a replay step gets its gradients (AcerConfig.gradient_from)",
    )
    p.add_argument(
        "--contraction",
        choices=("dot", "reduce"),
        help="explicit perceptron layers as matmuls or reductions"
        " (AcerConfig.contraction)",
    )
    p.add_argument(
        "--replay-unroll",
        type=int,
        help="unroll factor of the replay scan (AcerConfig.replay_unroll)",
    )


def with_build_flags(config, args: argparse.Namespace):
    """``config`` with the build flags (``add_build_flags``) applied if given.

    Same learner, different kernels (``docs/bench_replay.md``); the config
    re-validates, so a bad combination is refused before anything compiles.
    """
    changes = {
        field: value
        for field, value in (
            ("gradient_from", args.gradient_from),
            ("contraction", args.contraction),
            ("replay_unroll", args.replay_unroll),
        )
        if value is not None
    }
    return dataclasses.replace(config, **changes) if changes else config


def run_sweep_from_args(
    spec, args: argparse.Namespace, *, default_out: str, smooth: int = 10
):
    """Runs ``spec`` with the output/resume/progress flags and prints a line."""
    from acerjax.experiment.sweep import run_sweep  # keeps this module light

    result = run_sweep(
        spec,
        pathlib.Path(args.out or default_out),
        ckpt_dir=args.ckpt_dir,
        resume=not args.no_resume,
        progress=False if args.no_progress else (True if args.progress else None),
        smooth=smooth,
    )
    print(
        f"wrote {result.csv_path} and {len(result.figures)} figures "
        f"({result.wall_seconds:.0f} s, {result.chunks_run} chunks)"
    )
    return result
