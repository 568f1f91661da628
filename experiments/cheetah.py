"""MJX half-cheetah: fixed-point step-sizes vs constant step-sizes (Figs. 11–13).

All learners (settings × seeds) are one vmapped program over a batched MJX
half-cheetah (truncated episodes: 1000 steps by default, ``--time-scale``
picks another control interval and episode length); the run is split into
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
from acerjax.experiment.cli import SweepScript, pick, positive_int

SIZES = {
    "small": dict(
        seeds=2,
        env_steps=20_000,
        constants=(1e-5,),
        comp_steps=10,
        buffer_size=20_000,
        chunk_steps=2000,
    ),
    "paper": dict(
        seeds=10,
        env_steps=1_000_000,
        constants=(1e-3, 1e-4, 1e-5, 1e-6),
        comp_steps=30,
        buffer_size=100_000,
        chunk_steps=20_000,
    ),
}


def add_flags(p):
    p.add_argument(
        "--env-steps", type=positive_int, help="environment steps per learner"
    )
    p.add_argument("--buffer-size", type=positive_int, help="replay database size")
    p.add_argument("--solver-iterations", type=positive_int, default=4)
    p.add_argument("--ls-iterations", type=positive_int, default=8)
    p.add_argument(
        "--time-scale",
        default=None,
        help="a preset of acerjax.envs.cheetah.TIME_SCALES: control interval and "
        "episode length, e.g. brax (0.05 s, 1000 steps) or paper (0.02 s, 250 "
        "steps); default: the environment's own",
    )


def make_env(args):
    """The half-cheetah the flags describe (imports MuJoCo: only when run)."""
    from acerjax.envs.cheetah import HalfCheetah

    solver = dict(
        solver_iterations=args.solver_iterations, ls_iterations=args.ls_iterations
    )
    if args.time_scale is None:
        return HalfCheetah(**solver)
    # An unknown name is a ValueError: the scaffold reports it as a flag error.
    return HalfCheetah.from_time_scale(args.time_scale, **solver)


def build_spec(args, size):
    # Imported here: --help and flag errors need neither orbax nor matplotlib.
    from acerjax.experiment.sweep import SweepSpec

    env_steps = pick(args, size, "env_steps")
    env = make_env(args)
    config = half_cheetah_preset(
        env,
        comp_steps=pick(args, size, "comp_steps"),
        buffer_size=pick(args, size, "buffer_size"),
        intensity=LinearRamp(min_capacity=100),
        max_episodes=env_steps // int(env.default_params.max_steps) + 2,
    )
    return SweepSpec(
        name="cheetah",
        config=config,
        constants=tuple(pick(args, size, "constants")),
        include_fixed_point=not args.no_fixed_point,
        seeds=pick(args, size, "seeds"),
        episodes=None,
        env_steps=env_steps,
        chunk_steps=pick(args, size, "chunk_steps"),
        seed=args.seed,
    )


SCRIPT = SweepScript(
    name="cheetah",
    description=__doc__.splitlines()[0],
    sizes=SIZES,
    add_flags=add_flags,
    build_spec=build_spec,
    smooth=3,
)


if __name__ == "__main__":
    SCRIPT.main()
