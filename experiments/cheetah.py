"""MJX half-cheetah: fixed-point step-sizes vs constant step-sizes (Figs. 11–13).

All learners (settings × seeds) are one vmapped program over a batched MJX
half-cheetah (1000-step episodes, truncated); the run is split into
checkpointed chunks and resumes when rerun with the same flags.

    python experiments/cheetah.py          # small default (5–10 min, 2 CPU cores)
    python experiments/cheetah.py --size paper --out docs/results  # 10⁶ steps

The solver default (iterations=4, ls_iterations=8) follows
docs/bench_cheetah_solver.md: it reproduces the default solver's physics to
3e-11 per step at a fraction of its cost, while iterations=1/ls=4 changes the
physics and can blow up.
"""

from __future__ import annotations

from acerjax.acer import LinearRamp, half_cheetah_preset
from acerjax.envs.cheetah import HalfCheetah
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
        env_steps=20_000,
        constants=("1e-5",),
        comp_steps=10,
        buffer_size=20_000,
        chunk_steps=2000,
    ),
    "paper": dict(
        seeds=10,
        env_steps=1_000_000,
        constants=("1e-3", "1e-4", "1e-5", "1e-6"),
        comp_steps=30,
        buffer_size=100_000,
        chunk_steps=20_000,
    ),
}


def main(argv=None):
    # Before any JAX computation: joins a multi-process run when launched as
    # one (docs/scaling.md); a no-op otherwise.
    maybe_initialize_distributed()
    p = sweep_parser(__doc__.splitlines()[0], SIZES)
    p.add_argument("--env-steps", type=int, help="environment steps per learner")
    p.add_argument("--buffer-size", type=int, help="replay database size")
    p.add_argument("--solver-iterations", type=int, default=4)
    p.add_argument("--ls-iterations", type=int, default=8)
    args = p.parse_args(argv)
    size = SIZES[args.size]
    env_steps = pick(args, size, "env_steps")
    env = HalfCheetah(
        solver_iterations=args.solver_iterations, ls_iterations=args.ls_iterations
    )
    config = half_cheetah_preset(
        env,
        comp_steps=pick(args, size, "comp_steps"),
        buffer_size=pick(args, size, "buffer_size"),
        intensity=LinearRamp(min_capacity=100),
        max_episodes=env_steps // 1000 + 2,
    )
    config = with_build_flags(config, args)
    spec = SweepSpec(
        name="cheetah",
        config=config,
        constants=parse_constants(pick(args, size, "constants")),
        include_fixed_point=not args.no_fixed_point,
        seeds=pick(args, size, "seeds"),
        episodes=None,
        env_steps=env_steps,
        chunk_steps=pick(args, size, "chunk_steps"),
        seed=args.seed,
    )
    run_sweep_from_args(spec, args, default_out=f"runs/cheetah-{args.size}", smooth=3)


if __name__ == "__main__":
    main()
