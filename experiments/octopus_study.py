"""Octopus arm beyond the paper: more seeds, every reconstructed choice, α₀.

Each question is a set of settings (arms, :mod:`acerjax.experiment.ablation`)
compared with the default fixed-point learner on the final stage of the run:

* ``settings``: the paper's five settings (fixed point, constant 10⁻¹…10⁻⁴);
* ``k0``, ``kappa0``, ``n_min``: the numeric reconstructed choices;
* ``scaling``, ``hbar_floor``, ``increment``: the formula choices;
* ``alpha0_actor``, ``alpha0_critic``: the fixed point's own α₀;
* ``replay``: the same fixed-point learner with the other replay (fused
  Pallas kernel against the XLA reference).

Every arm but the other replay's shares the learner axis of one program
(the fixed point's formula choices are per-learner codes, chosen by
selects); the other replay is a second program. The programs run back to
back, each a resumable sweep (``{name}_curves.csv`` in the sweep's CSV
format, ``setting`` naming the arm). A call stops starting chunks after
``--deadline`` seconds and rerunning the same command resumes; once every
program is complete (or with ``--analyse``) the analysis writes, under
``--out``: ``questions/{question}_curves.csv`` (the arms of a question and
the reference), ``effects.csv``, ``tables.md`` (one table per question:
effect with its 95 % interval, test, seeds, conclusion) and
``figures/{question}.png``.

    python experiments/octopus_study.py --size paper --plan   # programs, learners
    python experiments/octopus_study.py --size paper --plan \
        --scaling learner_scaling.json    # and each one's longest run
    python experiments/octopus_study.py --size paper --out runs/octopus_study \\
        --deadline 480 --export $OUT      # one call on a card; rerun to go on
    python experiments/octopus_study.py --size paper --out runs/octopus_study \\
        --programs octopus_study --deadline 480   # this program only
    python experiments/octopus_study.py --size tiny --out /tmp/study   # CPU smoke
    python experiments/octopus_study.py --out runs/octopus_study --analyse

``--grid FILE`` replaces the built-in questions by a grid file's arms
(TOML/JSON, :func:`acerjax.experiment.ablation.load_grid`); it must hold the
reference arm (``--reference``, default ``fixed_point``).
"""

from __future__ import annotations

import argparse
import datetime
import json
import pathlib
import shutil
import subprocess
import sys
import time

from acerjax.acer import LinearRamp, octopus_preset
from acerjax.experiment.ablation import (
    Arm,
    axis_arms,
    describe_arms,
    load_grid,
    programs,
)

NAME = "octopus_study"
PROGRAM_MARGIN = 120  # seconds (see main)
REFERENCE = "fixed_point"

# Seeds per kind of question, and the run's budget, per size.
SIZES = {
    "paper": dict(
        episodes=240,
        steps_per_episode=500,
        final=20,
        comp_steps=100,
        min_capacity=1000,
        chunk_steps=5000,
        replay_impl="pallas",
        seeds=dict(settings=30, choice=20, alpha0=10, replay=30),
        networks={},
        questions=None,  # all
    ),
    "tiny": dict(
        episodes=4,
        steps_per_episode=50,
        final=2,
        comp_steps=2,
        min_capacity=20,
        chunk_steps=100,
        replay_impl="xla",
        seeds=dict(settings=2, choice=2, alpha0=2, replay=2),
        networks=dict(actor_hidden=8, critic_hidden=8, buffer_size=256),
        # A numeric question and a formula choice, on one learner axis.
        questions=("settings", "k0", "hbar_floor"),
    ),
}

# question: (what it asks, key, values, kind of seeds); the programs run in
# this order (the base program first, then the replay question's).
QUESTIONS = {
    "settings": (
        "the paper's five settings",
        "constant",
        ["fixed_point", 1e-1, 1e-2, 1e-3, 1e-4],
        "settings",
    ),
    "replay": ("the other replay implementation", "replay_impl", None, "replay"),
    "k0": ("k₀, periods at the origin", "fixed_point.k0", [0, 1, 5], "choice"),
    "kappa0": (
        "κ₀, the early instability test",
        "fixed_point.kappa0",
        [0.25, 1.0],
        "choice",
    ),
    "n_min": ("n_min, the shortest period", "fixed_point.n_min", [3, 5], "choice"),
    "scaling": (
        "line 26, how h̄ follows ‖G*‖²",
        "fixed_point.scaling",
        ["decay", "current"],
        "choice",
    ),
    "hbar_floor": (
        "line 24, the floor of h̄",
        "fixed_point.hbar_floor",
        ["scaled"],
        "choice",
    ),
    "increment": (
        "line 25, the form of the β update",
        "fixed_point.increment",
        ["exp"],
        "choice",
    ),
    "alpha0_actor": (
        "the actor's α₀ (default 0.2)",
        "actor_fixed_point.alpha0",
        [0.05, 0.1, 0.4, 0.8],
        "alpha0",
    ),
    "alpha0_critic": (
        "the critic's α₀ (default 0.3)",
        "critic_fixed_point.alpha0",
        [0.05, 0.1, 0.2, 0.4, 0.8],
        "alpha0",
    ),
}
DEFAULTS = {  # the reference's value of each question's key, for the tables
    "k0": 3,
    "kappa0": 0.5,
    "n_min": 2,
    "scaling": "max",
    "hbar_floor": "sq_norm",
    "increment": "rel",
    "alpha0_actor": 0.2,
    "alpha0_critic": 0.3,
}
DIGITS = {"success": 3, "return": 1, "success_length": 0}


def study_arms(size: dict, questions) -> list[Arm]:
    """The built-in questions' arms; the reference always comes first."""
    seeds = size["seeds"]
    arms = [Arm(REFERENCE, seeds=seeds["settings"], question="settings")]
    for q in questions:
        _, key, values, kind = QUESTIONS[q]
        if q == "replay":
            values = ["xla" if size["replay_impl"] == "pallas" else "pallas"]
        new = axis_arms(key, values, seeds=seeds[kind], question=q)
        arms += [a for a in new if a.name != REFERENCE]
    return arms


def build_config(size: dict):
    return octopus_preset(
        comp_steps=size["comp_steps"],
        intensity=LinearRamp(min_capacity=size["min_capacity"]),
        max_episodes=size["episodes"] + 50,
        replay_impl=size["replay_impl"],
        env=_env(size["steps_per_episode"]),
        **size["networks"],
    )


def _env(steps_per_episode: int):
    from acerjax.envs.octopus import OctopusArm

    if steps_per_episode == 500:  # OctopusArm's own limit
        return OctopusArm()

    class ShortOctopusArm(OctopusArm):
        """Episodes of at most ``steps_per_episode`` steps, no start perturbation.

        For the CPU smoke run: the perturbation's physics loop would double
        the compile time of the learner's init.
        """

        @property
        def default_params(self):
            params = super().default_params
            return params.replace(max_steps=steps_per_episode, perturb_max_steps=0)

    return ShortOctopusArm()


def sweep_specs(args, size: dict, arms: list[Arm]):
    """One :class:`SweepSpec` per program, the base program first."""
    from acerjax.experiment.sweep import SweepSpec

    config = build_config(size)
    episodes = size["episodes"]
    specs = []
    for p in programs(config, arms):
        specs.append(
            SweepSpec(
                name=p.sweep_name(NAME),
                config=p.config,
                constants=(),
                include_fixed_point=False,
                seeds=max(a.seeds for a in p.arms),
                episodes=episodes,
                env_steps=episodes * size["steps_per_episode"],
                chunk_steps=args.chunk_steps or size["chunk_steps"],
                seed=args.seed,
                arms=p.arms,
            )
        )
    return specs


def complete(out: pathlib.Path, spec) -> bool:
    """Whether the program's last call ended it (its summary says so)."""
    path = out / f"{spec.name}_summary.json"
    if not path.exists():
        return False
    s = json.loads(path.read_text())
    if s["settings"] != [a.name for a in spec.arms]:
        return False  # another design's run: its checkpoint is refused by name
    frozen = len(s["faulted_learners"]) == s["learners"]
    return (
        frozen
        or s["episodes_min"] >= spec.episodes
        or s["env_steps_per_learner"] >= spec.env_steps
    )


def describe(specs, arms, size, reference: str) -> dict:
    """What ``study.json`` records: the design and this call (``calls``)."""
    import jax

    try:
        # "-dirty" where the tree differs from the commit (a copied tree).
        commit = subprocess.run(
            ["git", "describe", "--always", "--dirty", "--abbrev=40"],
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        commit = None
    call = {
        "date": datetime.date.today().isoformat(),
        "device": jax.devices()[0].device_kind,
        "backend": jax.default_backend(),
        "commit": commit,
    }
    return {
        "calls": [call],
        "reference": reference,
        "episodes": size["episodes"],
        "final_stage": [size["episodes"] - size["final"], size["episodes"]],
        "programs": [
            {
                "name": s.name,
                "learners": sum(a.seeds for a in s.arms),
                "arms": [a.name for a in s.arms],
            }
            for s in specs
        ],
        "arms": describe_arms(arms),
    }


def print_plan(specs, scaling: dict | None = None) -> None:
    """The programs and their arms; with ``scaling`` each one's longest run.

    ``scaling``: a ``bench_learner_scaling.py --json`` result; a program's
    bound is its ``env_steps`` at the measured ms per environment step,
    interpolated in the learner count (the run is shorter when every learner
    finishes its episodes sooner).
    """
    total, bound = 0, 0.0
    for s in specs:
        n = sum(a.seeds for a in s.arms)
        total += n
        line = f"{s.name}: {n} learners, replay {s.config.replay_impl}"
        if scaling is not None:
            ms = ms_per_step(scaling, s.config.replay_impl, n)
            minutes = s.env_steps * ms / 6e4
            bound += minutes
            line += f", at most {minutes:.1f} min ({ms:.2f} ms × {s.env_steps} steps)"
        print(line)
        for a in s.arms:
            print(f"  {a.name:28s} {a.seeds:3d} seeds  ({a.question})")
    print(f"{len(specs)} programs, {total} learners")
    if scaling is not None:
        print(
            f"at most {bound:.1f} min of chunks on {scaling['device']}"
            f" ({scaling['date']}), compiles apart"
        )


def ms_per_step(scaling: dict, replay_impl: str, learners: int) -> float:
    """ms per environment step at ``learners``, interpolated from the rows."""
    import numpy as np

    rows = sorted(
        (r["learners"], r["ms_per_env_step"])
        for r in scaling["rows"]
        if r["replay_impl"] == replay_impl
    )
    if not rows:
        raise ValueError(f"the scaling file has no row of replay_impl={replay_impl!r}")
    x, y = zip(*rows, strict=True)
    if learners > x[-1] and len(x) > 1:  # beyond the rows: the last slope
        slope = (y[-1] - y[-2]) / (x[-1] - x[-2])
        return float(y[-1] + slope * (learners - x[-1]))
    return float(np.interp(learners, x, y))


def analyse(out: pathlib.Path) -> pathlib.Path:
    """Tables, effects, per-question CSVs and figures from the study's CSVs."""
    from acerjax.analysis.study_report import write_report

    titles = {}
    for question, (what, *_) in QUESTIONS.items():
        default = DEFAULTS.get(question)
        note = "" if default is None else f" (reference: {default})"
        titles[question] = what + note
    return write_report(out, titles=titles, distribution=("replay",), digits=DIGITS)


def export(out: pathlib.Path, to: pathlib.Path) -> None:
    """Copies the results so far (no checkpoints) to ``to``."""
    to.mkdir(parents=True, exist_ok=True)
    for pattern in (
        "*_curves.csv",
        "*_summary.json",
        "study.json",
        "effects.csv",
        "tables.md",
    ):
        for f in out.glob(pattern):
            shutil.copy2(f, to / f.name)
    for folder in ("questions", "figures"):
        if (out / folder).is_dir():
            shutil.copytree(out / folder, to / folder, dirs_exist_ok=True)


def parser() -> argparse.ArgumentParser:
    from acerjax.experiment.cli import SweepParser, positive_int

    p = SweepParser(description=__doc__.splitlines()[0])
    p.add_argument("--size", choices=sorted(SIZES), default="paper")
    p.add_argument(
        "--out", default=None, help="results folder (runs/octopus_study-SIZE)"
    )
    p.add_argument(
        "--questions",
        nargs="+",
        choices=list(QUESTIONS),
        help="the questions to run (default: the size's)",
    )
    p.add_argument("--grid", default=None, help="a TOML/JSON grid file instead")
    p.add_argument(
        "--reference", default=REFERENCE, help="the arm all are compared with"
    )
    p.add_argument("--chunk-steps", type=positive_int, help="env steps per checkpoint")
    p.add_argument("--seed", type=int, default=0, help="base PRNG seed")
    p.add_argument(
        "--deadline",
        type=float,
        default=None,
        help="seconds after which no new chunk starts, and no new program in "
        f"the last {PROGRAM_MARGIN} s before it (rerun to resume)",
    )
    p.add_argument(
        "--programs",
        nargs="+",
        default=None,
        help="run only these programs of the design (names as --plan prints"
        " them), e.g. those that fit the machine's time; rerun for the rest",
    )
    p.add_argument(
        "--plan", action="store_true", help="print the programs, run nothing"
    )
    p.add_argument(
        "--scaling",
        default=None,
        help="with --plan: a bench_learner_scaling.py JSON (bounds each program)",
    )
    p.add_argument("--analyse", action="store_true", help="only the analysis")
    p.add_argument("--export", default=None, help="copy the results here at the end")
    p.add_argument("--no-progress", action="store_true")
    return p


def main(argv=None) -> int:
    start = time.time()
    p = parser()
    args = p.parse_args(argv)
    size = SIZES[args.size]
    out = pathlib.Path(args.out or f"runs/{NAME}-{args.size}")
    if args.analyse:
        print(f"tables: {analyse(out)}")
        if args.export:
            export(out, pathlib.Path(args.export))
        return 0
    try:
        if args.grid:
            arms = load_grid(args.grid, seeds=size["seeds"]["choice"])
        else:
            arms = study_arms(size, args.questions or size["questions"] or QUESTIONS)
        if args.reference not in [a.name for a in arms]:
            raise ValueError(
                f"the grid has no arm named {args.reference!r} (--reference)"
            )
        specs = sweep_specs(args, size, arms)
        unknown = sorted(set(args.programs or ()) - {s.name for s in specs})
        if unknown:
            raise ValueError(
                f"argument --programs: no program {unknown} in the design"
                f" ({[s.name for s in specs]})"
            )
    except (ValueError, OSError) as e:
        p.error(str(e))
    if args.plan:
        scaling = (
            json.loads(pathlib.Path(args.scaling).read_text()) if args.scaling else None
        )
        try:
            print_plan(specs, scaling)
        except ValueError as e:
            p.error(f"argument --scaling: {e}")
        return 0

    from acerjax.experiment.checkpoint import CheckpointError
    from acerjax.experiment.sweep import run_sweep

    out.mkdir(parents=True, exist_ok=True)
    design = describe(specs, arms, size, args.reference)
    record = out / "study.json"
    if record.exists():
        before = json.loads(record.read_text())
        fields = ("reference", "final_stage", "programs", "arms")
        differ = [f for f in fields if before.get(f) != design[f]]
        if differ:
            p.exit(2, f"{p.prog}: error: {out} holds another study: {differ} differ\n")
        design["calls"] = before["calls"] + design["calls"]  # every call's device
    record.write_text(json.dumps(design, indent=1))
    deadline = None if args.deadline is None else start + args.deadline
    for spec in specs:
        if complete(out, spec):
            print(f"{spec.name}: complete")
            continue
        if args.programs is not None and spec.name not in args.programs:
            continue
        # A program's first chunk waits for its compile (and, on a resume,
        # the restore): none starts in the last PROGRAM_MARGIN seconds.
        if deadline is not None and time.time() > deadline - PROGRAM_MARGIN:
            break
        try:
            run_sweep(
                spec,
                out,
                progress=False if args.no_progress else None,
                smooth=max(1, size["final"] // 2),
                deadline=deadline,
            )
        except CheckpointError as e:  # another design in the same --out
            p.exit(2, f"{p.prog}: error: {e}\n")
        print(
            f"{spec.name}: {'complete' if complete(out, spec) else 'stopped'}"
            f" after {time.time() - start:.0f} s",
            flush=True,
        )
    left = [s.name for s in specs if not complete(out, s)]
    if left:
        print(f"not finished: {left}; rerun the same command to resume")
    else:
        print(f"tables: {analyse(out)}")
    if args.export:
        export(out, pathlib.Path(args.export))
    return 3 if left else 0


if __name__ == "__main__":
    sys.exit(main())
