"""Half-cheetah: fixed-point step-sizes vs constant step-sizes (Figs. 11–13).

``--env mjx`` (default) runs MuJoCo's half-cheetah; ``--env paper`` the
paper's own (dotRL's simulator, ``acerjax.envs.PaperHalfCheetah``, float64:
the script turns on ``jax_enable_x64`` before anything compiles; the learner
stays float32), whose rewards are those of Figs. 11–13, in episodes of
``--episode-steps`` (dotRL's 500) and the paper's budget of 8.75·10⁵ steps
with ``--size paper``; ``--time-scale`` and the solver and backend flags are
MJX's only.

All learners (settings × seeds) are one vmapped program over a batched
half-cheetah, truncated at the episode length of ``--time-scale``
(``acerjax.envs.cheetah.TIME_SCALES``: ``brax``, 0.05 s × 1000 steps, or
``paper``, 0.02 s × 250 steps); the run is split into checkpointed chunks and
resumes when rerun with the same flags. ``--backend`` picks the physics:
``c`` (MuJoCo's C engine, the CPU default), ``jax`` (MJX, the GPU default).

    python experiments/cheetah.py          # small default (5–10 min, 2 CPU cores)
    python experiments/cheetah.py --size paper --out docs/results  # Section 6.2
    python experiments/cheetah.py --env paper --size paper --out docs/results

``--size paper`` is the paper's sweep: 10 seeds × {fixed point, 10⁻³, 10⁻⁴,
10⁻⁵, 10⁻⁶} at the paper's time scale, 3500 episodes of 250 steps each.

The solver default (iterations=4, ls_iterations=8) follows
docs/bench_cheetah_solver.md: it reproduces the default solver's physics to
3e-11 per step at a fraction of its cost, while iterations=1/ls=4 changes the
physics and can blow up.
"""

from __future__ import annotations

from acerjax.acer import LinearRamp, half_cheetah_preset, paper_half_cheetah_preset
from acerjax.experiment.cli import SweepScript, pick, positive_int

# env_steps None: the time scale's full budget (TIME_SCALES[...].env_steps).
SIZES = {
    "small": dict(
        seeds=2,
        time_scale="brax",
        env_steps=20_000,
        constants=(1e-5,),
        comp_steps=10,
        buffer_size=20_000,
        chunk_steps=2000,
    ),
    "paper": dict(
        seeds=10,
        time_scale="paper",
        env_steps=None,
        constants=(1e-3, 1e-4, 1e-5, 1e-6),
        comp_steps=30,
        buffer_size=100_000,
        chunk_steps=25_000,
    ),
}
# MJX's Warp backend is not offered: it needs warp-lang, which no extra installs.
BACKENDS = ("auto", "jax", "c")


ENVS = ("mjx", "paper")
# The keys of acerjax.envs.cheetah.TIME_SCALES, written out so that parsing
# the flags (and --env paper) needs no MuJoCo; a test checks they agree.
TIME_SCALE_NAMES = ("brax", "paper")


def add_flags(p):
    p.add_argument(
        "--env",
        choices=ENVS,
        default="mjx",
        help="mjx (MuJoCo's half-cheetah) or paper (the paper's own, dotRL's "
        "simulator, float64)",
    )
    p.add_argument(
        "--episode-steps",
        type=positive_int,
        help="episode length of --env paper (default dotRL's 500)",
    )
    p.add_argument(
        "--c-threads",
        type=positive_int,
        default=1,
        help="--backend c: host threads stepping the batch (same results for "
        "any number; on a card's 16-core host, 16 threads run the default "
        "solver at 0.90 ms per control step for 50 environments, "
        "docs/bench_cheetah_solver.md)",
    )
    p.add_argument(
        "--physics",
        choices=("auto", "xla", "pallas"),
        default="auto",
        help="--env paper's physics: xla (the reference), pallas (the fused "
        "control step) or auto (pallas on a GPU, where it is 16x faster at 50 "
        "environments, docs/paper_cheetah.md; xla elsewhere)",
    )
    p.add_argument(
        "--env-steps",
        type=positive_int,
        help="environment steps per learner (default: the size's, or the time "
        "scale's full budget)",
    )
    p.add_argument("--buffer-size", type=positive_int, help="replay database size")
    p.add_argument("--solver-iterations", type=positive_int, default=4)
    p.add_argument("--ls-iterations", type=positive_int, default=8)
    p.add_argument(
        "--time-scale",
        choices=TIME_SCALE_NAMES,
        default=None,
        help="control interval, episode length and episode budget: brax (0.05 s, "
        "1000 steps, 350 episodes) or paper (0.02 s, 250 steps, 3500 episodes); "
        "default: the size's",
    )
    p.add_argument(
        "--backend",
        choices=BACKENDS,
        default="auto",
        help="physics: c (MuJoCo's C engine), jax (MJX) or auto (c on a CPU, "
        "jax otherwise)",
    )


def make_env(args, time_scale):
    """The half-cheetah the flags describe (imports MuJoCo: only when run)."""
    if args.env == "paper":
        import jax

        # The simulator is float64; set before anything compiles (the
        # learner keeps float32 under x64).
        jax.config.update("jax_enable_x64", True)
        from acerjax.envs.paper_cheetah import PaperHalfCheetah
        from acerjax.envs.paper_cheetah.env import EPISODE_STEPS

        physics = args.physics
        if physics == "auto":
            physics = "pallas" if jax.default_backend() == "gpu" else "xla"
        return PaperHalfCheetah(
            max_steps=args.episode_steps or EPISODE_STEPS, physics=physics
        )
    from acerjax.envs.cheetah import HalfCheetah

    return HalfCheetah.from_time_scale(
        time_scale,
        solver_iterations=args.solver_iterations,
        ls_iterations=args.ls_iterations,
        backend=args.backend,
        c_threads=args.c_threads,
    )


def build_config(args, size):
    """The learner config of the flags and size: the preset at the time scale."""
    learner = dict(
        comp_steps=pick(args, size, "comp_steps"),
        buffer_size=pick(args, size, "buffer_size"),
        intensity=LinearRamp(min_capacity=100),
        replay_impl=args.replay_impl,
    )
    if args.env == "paper":
        if args.time_scale is not None:
            raise ValueError("argument --time-scale: applies to --env mjx only")
        config = paper_half_cheetah_preset(make_env(args, None), **learner)
    else:
        if args.physics != "auto":
            raise ValueError("argument --physics: applies to --env paper only")
        if args.episode_steps is not None:
            raise ValueError("argument --episode-steps: applies to --env paper only")
        time_scale = pick(args, size, "time_scale")
        config = half_cheetah_preset(
            make_env(args, time_scale), time_scale=time_scale, **learner
        )
    env_steps = pick(args, size, "env_steps") or config.num_env_steps
    # A budget beyond the time scale's needs room for its extra episodes.
    episode_length = int(config.env.default_params.max_steps)
    max_episodes = max(config.max_episodes, -(-env_steps // episode_length))
    return config.replace(max_episodes=max_episodes, num_env_steps=env_steps)


def build_spec(args, size):
    # Imported here: --help and flag errors need neither orbax nor matplotlib.
    from acerjax.experiment.sweep import SweepSpec

    config = build_config(args, size)
    return SweepSpec(
        name="paper_cheetah" if args.env == "paper" else "cheetah",
        config=config,
        constants=tuple(pick(args, size, "constants")),
        include_fixed_point=not args.no_fixed_point,
        seeds=pick(args, size, "seeds"),
        episodes=None,
        env_steps=config.num_env_steps,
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
