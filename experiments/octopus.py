"""Octopus arm: fixed-point step-sizes vs constant step-sizes (paper Figs. 5–9).

All learners (settings × seeds) are one vmapped program; the run is split into
checkpointed chunks and resumes when rerun with the same flags. Results go to
``runs/octopus-{size}`` (``--out``): the curves CSV, a summary JSON, figures.

    python experiments/octopus.py                 # small default (2-core CPU)
    python experiments/octopus.py --size paper --out docs/results   # full sweep

The small default keeps the paper's learner and task and shrinks the budget:
the fixed point against the best constant of the paper-size sweep (10⁻³),
5 seeds each, 20 episodes, comp_steps 20 (paper 100), min_capacity 200
(paper 1000). ``--size paper`` is the paper's setting (10 seeds, constants
10⁻¹…10⁻⁴, comp_steps 100, 240 episodes).
"""

from __future__ import annotations

from acerjax.acer import LinearRamp, octopus_preset
from acerjax.experiment.cli import SweepScript, pick, positive_int

SIZES = {
    "small": dict(
        seeds=5,
        episodes=20,
        constants=(1e-3,),
        comp_steps=20,
        min_capacity=200,
        chunk_steps=1000,
    ),
    "paper": dict(
        seeds=10,
        episodes=240,
        constants=(1e-1, 1e-2, 1e-3, 1e-4),
        comp_steps=100,
        min_capacity=1000,
        chunk_steps=5000,
    ),
}

# An episode ends at the goal or after this many steps (OctopusArm's default).
STEPS_PER_EPISODE = 500


def add_flags(p):
    p.add_argument("--episodes", type=positive_int, help="episodes per learner")
    p.add_argument(
        "--max-steps",
        type=positive_int,
        help=f"env steps per learner at most (default episodes × {STEPS_PER_EPISODE})",
    )


def build_spec(args, size):
    # Imported here: --help and flag errors need neither orbax nor matplotlib.
    from acerjax.experiment.sweep import SweepSpec

    episodes = pick(args, size, "episodes")
    config = octopus_preset(
        comp_steps=pick(args, size, "comp_steps"),
        intensity=LinearRamp(min_capacity=size["min_capacity"]),
        max_episodes=episodes + 50,
        replay_impl=args.replay_impl,
    )
    return SweepSpec(
        name="octopus",
        config=config,
        constants=tuple(pick(args, size, "constants")),
        include_fixed_point=not args.no_fixed_point,
        seeds=pick(args, size, "seeds"),
        episodes=episodes,
        env_steps=episodes * STEPS_PER_EPISODE
        if args.max_steps is None
        else args.max_steps,
        chunk_steps=pick(args, size, "chunk_steps"),
        seed=args.seed,
    )


# Printed after the small run's report.
SMALL_NOTE = """\
What this small run can show: the fixed point finds its step-sizes on-line,
with no tuning (β starts at 1, is halved until stable, then keeps falling:
figures/octopus_step_sizes.png), and whether it learns at least as fast as
the best hand-picked constant over the first 20 episodes. What it cannot
show: the paper's result after 240 episodes (efficiency ~0.94, ~115 steps
to the goal) or the comparison with every constant; 5 seeds detect only
large differences. The paper-size sweep (10 seeds, 5 settings, 240
episodes, an H100) and its per-stage tables are in docs/RESULTS.md; run it
with --size paper."""

SCRIPT = SweepScript(
    name="octopus",
    description=__doc__.splitlines()[0],
    sizes=SIZES,
    add_flags=add_flags,
    build_spec=build_spec,
    notes={"small": SMALL_NOTE},
)


if __name__ == "__main__":
    SCRIPT.main()
