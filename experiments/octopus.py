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

from acerjax.acer import LinearRamp, octopus_preset
from acerjax.experiment.cli import (
    pick,
    run_sweep_from_args,
    sweep_parser,
    with_build_flags,
)
from acerjax.experiment.sharding import maybe_initialize_distributed
from acerjax.experiment.sweep import SweepSpec, parse_constants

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
    # Before any JAX computation: joins a multi-process run when launched as
    # one (docs/scaling.md); a no-op otherwise.
    maybe_initialize_distributed()
    p = sweep_parser(__doc__.splitlines()[0], SIZES)
    p.add_argument("--episodes", type=int, help="episodes per learner")
    p.add_argument(
        "--max-steps", type=int, help="env steps per learner at most (episodes × 500)"
    )
    args = p.parse_args(argv)
    size = SIZES[args.size]
    episodes = pick(args, size, "episodes")
    config = octopus_preset(
        comp_steps=pick(args, size, "comp_steps"),
        intensity=LinearRamp(min_capacity=size["min_capacity"]),
        max_episodes=episodes + 50,
    )
    config = with_build_flags(config, args)
    spec = SweepSpec(
        name="octopus",
        config=config,
        constants=parse_constants(pick(args, size, "constants")),
        include_fixed_point=not args.no_fixed_point,
        seeds=pick(args, size, "seeds"),
        episodes=episodes,
        env_steps=args.max_steps or episodes * 500,
        chunk_steps=pick(args, size, "chunk_steps"),
        seed=args.seed,
    )
    run_sweep_from_args(spec, args, default_out=f"runs/octopus-{args.size}")


if __name__ == "__main__":
    main()
