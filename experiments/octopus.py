"""Octopus arm: fixed-point step-sizes vs constant step-sizes (paper Figs. 5–9).

All learners (settings × seeds) are one vmapped program; the run is split into
checkpointed chunks and resumes when rerun with the same flags.

    python experiments/octopus.py                 # small default (~10 min, CPU)
    python experiments/octopus.py --size paper --out docs/results   # full sweep

The small default keeps the paper's algorithm and task but shrinks the budget
(2 seeds, 3 settings, 20 replay steps per environment step, 30 episodes): it
shows the mechanics (halving from β₀ = 1, curves, resume), not the final
performance. ``--size paper`` is the paper's setting (10 seeds, constants
10⁻¹…10⁻⁴, comp_steps 100, 240 episodes).
"""

from __future__ import annotations

import argparse
import pathlib

from acerjax.acer import LinearRamp, octopus_preset
from acerjax.experiment.sweep import SweepSpec, parse_constants, run_sweep

SIZES = {
    "small": dict(
        seeds=2,
        episodes=30,
        constants=("1e-2", "1e-3"),
        comp_steps=20,
        min_capacity=200,
        chunk_steps=1000,
    ),
    "paper": dict(
        seeds=10,
        episodes=240,
        constants=("1e-1", "1e-2", "1e-3", "1e-4"),
        comp_steps=100,
        min_capacity=1000,
        chunk_steps=5000,
    ),
}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--size", choices=sorted(SIZES), default="small")
    p.add_argument("--seeds", type=int)
    p.add_argument("--episodes", type=int)
    p.add_argument("--constants", nargs="*", help="constant step-sizes, e.g. 1e-2")
    p.add_argument("--no-fixed-point", action="store_true")
    p.add_argument("--comp-steps", type=int, help="replay steps per env step")
    p.add_argument("--chunk-steps", type=int, help="env steps per checkpoint")
    p.add_argument(
        "--max-steps",
        type=int,
        default=None,
        help="env steps per learner at most (default episodes × 500)",
    )
    p.add_argument("--out", default=None, help="results folder")
    p.add_argument("--ckpt-dir", default=None)
    p.add_argument(
        "--no-resume", action="store_true", help="refuse to start if checkpoints exist"
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--no-progress", action="store_true")
    args = p.parse_args(argv)

    size = SIZES[args.size]
    pick = lambda name: (
        getattr(args, name) if getattr(args, name) is not None else size[name]
    )  # noqa: E731
    episodes = pick("episodes")
    config = octopus_preset(
        comp_steps=pick("comp_steps"),
        intensity=LinearRamp(min_capacity=size["min_capacity"]),
        max_episodes=max(episodes, 1) + 50,
    )
    spec = SweepSpec(
        name="octopus",
        config=config,
        constants=parse_constants(pick("constants")),
        include_fixed_point=not args.no_fixed_point,
        seeds=pick("seeds"),
        episodes=episodes,
        env_steps=args.max_steps or episodes * 500,
        chunk_steps=pick("chunk_steps"),
        seed=args.seed,
    )
    out = pathlib.Path(args.out or f"runs/octopus-{args.size}")
    result = run_sweep(
        spec,
        out,
        ckpt_dir=args.ckpt_dir,
        resume=not args.no_resume,
        progress=False if args.no_progress else None,
    )
    print(
        f"wrote {result.csv_path} and {len(result.figures)} figures "
        f"({result.wall_seconds:.0f} s, {result.chunks_run} chunks)"
    )


if __name__ == "__main__":
    main()
