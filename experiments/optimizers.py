"""Step-size methods inside the same ACER learner: fixed point vs optax methods.

The paper's learner (octopus arm, or the MJX half-cheetah with ``--env
cheetah``) with its actor and critic step rule replaced by, in turn:

* the paper's rules (one program): the fixed-point method and constant SGD
  over a step-size grid (Algorithms 4 and 2, ``FixedPointRule``);
* Adam over a learning-rate grid (``OptaxRule("adam")``);
* prodigy, dog, mechanize(sgd), schedule-free SGD and AdamW at optax's
  default learning rates (one setting each).

Each family is one vmapped program over settings × seeds; with ``--programs
mixed`` (the default on a GPU) all optax settings (the Adam grid and the five
learning-rate-free methods) are one program too (``OptaxMixtureRule``: each
learner computes every method's update and applies its own, which a
launch-bound GPU runs in about the time of one method). Each program runs in
checkpointed chunks (``--ckpt-dir``; rerunning the same command resumes), so a
run longer than one device call continues in the next. Octopus learners
run until every (non-frozen) learner finished ``--episodes`` episodes;
half-cheetah learners run ``--env-steps`` steps (1000-step episodes). Per
setting: final return (mean of the last 10 % of the episodes), area under the
curve (mean return over all episodes), mean ± std over seeds, and the number
of hyperparameter values the method's family needed (its grid size).

    python experiments/optimizers.py                      # octopus, small (CPU)
    python experiments/optimizers.py --size paper         # 10 seeds, full grids
    python experiments/optimizers.py --env cheetah --env-steps 20000
    python experiments/optimizers.py --size paper --programs mixed \
        --ckpt-dir runs/opt-ckpt --out runs/opt     # rerun to resume

Writes ``summary.csv``, ``summary.md``, ``curves.csv`` (one row per learner
and episode) and ``returns.png`` (mean return of each method's best setting,
by area under the curve) into ``--out``.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import datetime
import math
import pathlib
import platform
import time

import jax
import numpy as np
from matplotlib.figure import Figure

from acerjax.acer import (
    OPTAX_METHODS,
    FixedPointRule,
    LinearRamp,
    OptaxMixtureRule,
    OptaxRule,
    StepRule,
    make_learner,
    octopus_preset,
    stack_hparams,
    validate_hparams,
)
from acerjax.experiment.runner import run_chunks

SIZES = {
    "small": dict(
        seeds=2,
        episodes=12,
        env_steps=10_000,
        comp_steps=10,
        min_capacity=200,
        chunk_steps=1000,
        sgd=(1e-1, 1e-2, 1e-3, 1e-4),
        adam=(1e-2, 1e-3, 1e-4, 1e-5),
    ),
    "paper": dict(
        seeds=10,
        episodes=240,
        env_steps=1_000_000,
        comp_steps=None,  # the preset's (100 octopus, 30 cheetah)
        min_capacity=None,
        chunk_steps=5000,
        sgd=(1e-1, 1e-2, 1e-3, 1e-4),
        adam=(1e-2, 1e-3, 1e-4, 1e-5),
    ),
}
LEARNING_RATE_FREE = (
    "prodigy",
    "dog",
    "mechanize_sgd",
    "schedule_free_sgd",
    "schedule_free_adamw",
)


@dataclasses.dataclass(frozen=True)
class Setting:
    """One hyperparameter setting of a method (a row of the results)."""

    method: str  # "fixed_point", "sgd", "adam", an OPTAX_METHODS name
    label: str  # e.g. "adam lr=1e-03"
    use_fixed_point: bool
    learning_rate: float  # actor = critic; unused by the fixed point
    rule_index: int = 0  # the method's index in an OptaxMixtureRule


@dataclasses.dataclass(frozen=True)
class Family:
    """Settings sharing one step rule, hence one compiled program."""

    name: str
    rule: StepRule
    settings: tuple[Setting, ...]


def families(sgd_grid, adam_grid, *, mixed: bool = False) -> list[Family]:
    """The compared methods, grouped by program.

    ``mixed``: the optax settings (Adam grid, learning-rate-free methods) form
    one program with an ``OptaxMixtureRule``, instead of one per method.
    """
    paper = [Setting("fixed_point", "fixed point", True, 1e-3)] + [
        Setting("sgd", f"sgd lr={lr:.0e}", False, lr) for lr in sgd_grid
    ]
    out = [
        Family("paper", FixedPointRule(), tuple(paper)),
        Family(
            "adam",
            OptaxRule("adam"),
            tuple(Setting("adam", f"adam lr={lr:.0e}", False, lr) for lr in adam_grid),
        ),
    ]
    for name in LEARNING_RATE_FREE:
        lr = OPTAX_METHODS[name].default_learning_rate
        out.append(
            Family(
                name, OptaxRule(name), (Setting(name, f"{name} (default)", False, lr),)
            )
        )
    if not mixed:
        return out
    optax_families = out[1:]
    names = tuple(f.rule.name for f in optax_families)
    settings = tuple(
        dataclasses.replace(st, rule_index=names.index(f.rule.name))
        for f in optax_families
        for st in f.settings
    )
    return [out[0], Family("optax", OptaxMixtureRule(names), settings)]


def grid_size(method: str, fams: list[Family]) -> int:
    """Number of hyperparameter values the method needed (its settings)."""
    return sum(s.method == method for f in fams for s in f.settings)


def build_config(args, size):
    comp = args.comp_steps or size["comp_steps"]
    min_capacity = size["min_capacity"]
    overrides = {}
    if comp is not None:
        overrides["comp_steps"] = comp
    if args.env == "octopus":
        if min_capacity is not None:
            overrides["intensity"] = LinearRamp(min_capacity=min_capacity)
        return octopus_preset(max_episodes=args.episodes + 50, **overrides)
    from acerjax.acer import half_cheetah_preset
    from acerjax.envs.cheetah import HalfCheetah

    env = HalfCheetah(solver_iterations=4, ls_iterations=8)
    overrides["intensity"] = LinearRamp(min_capacity=100)
    if args.size == "small":
        overrides["buffer_size"] = 20_000
    return half_cheetah_preset(
        env, max_episodes=args.env_steps // 1000 + 2, **overrides
    )


def run_family(config, family, seeds, args, log):
    """Run one family (settings × seeds learners, one program) to the budget.

    Returns:
      ``(returns [S, seeds, E] with NaN past a learner's episodes, faulted
      [S, seeds], timing)``, timing in seconds (whole family; first chunk,
      which includes the compilation).
    """
    config = config.replace(step_rule=family.rule)
    learner = make_learner(config)
    settings = [
        config.hparams.replace(
            use_fixed_point=s.use_fixed_point,
            actor_step_size=s.learning_rate,
            critic_step_size=s.learning_rate,
            rule_index=s.rule_index,
        )
        for s in family.settings
        for _ in range(seeds)
    ]
    hparams = stack_hparams(settings)
    validate_hparams(learner.config, hparams)
    # Same seeds for every family: learner k of a setting gets seed k.
    base = jax.random.key(args.seed)
    keys = jax.numpy.stack(
        [jax.random.fold_in(base, k) for _ in family.settings for k in range(seeds)]
    )
    if args.env == "octopus":
        max_steps = args.episodes * 500
        need = args.episodes
    else:
        max_steps = args.env_steps
        need = args.env_steps // 1000
    init = learner.jit_batched_init()
    run = learner.jit_batched_run(args.chunk_steps)
    start = time.perf_counter()
    chunk_times = []

    def done(metrics):
        count = np.asarray(metrics["episode/count"])
        live = ~np.asarray(metrics["fault/flag"])
        return args.env == "octopus" and bool(np.all(count[live] >= need))

    def on_chunk(c, state, metrics):
        chunk_times.append(time.perf_counter() - start)
        count = np.asarray(metrics["episode/count"])
        fault = np.asarray(metrics["fault/flag"])
        live = ~fault
        log(
            f"  {family.name}: chunk {c}, {(c + 1) * args.chunk_steps} steps,"
            f" {chunk_times[-1]:.0f} s, episodes min"
            f" {int(count[live].min()) if live.any() else 0}, frozen {int(fault.sum())}"
        )

    result = run_chunks(
        lambda state: run(state, hparams),
        lambda: init(keys, hparams),
        total_chunks=math.ceil(max_steps / args.chunk_steps),
        ckpt_dir=pathlib.Path(args.ckpt_dir) / f"{args.env}-{family.name}",
        config=dict(
            env=type(config.env).__name__,
            # The learner's static fields, as the sweeps fingerprint them.
            config={
                f.name: repr(getattr(config, f.name))
                for f in dataclasses.fields(config)
                if f.name not in ("env", "num_env_steps")
            },
            family=family,
            seeds=seeds,
            seed=args.seed,
            chunk_steps=args.chunk_steps,
            budget=(need, max_steps),
        ),
        on_chunk=on_chunk,
        stop_when=done,
    )
    metrics = result.metrics
    first_chunk = chunk_times[0] if chunk_times else math.nan
    count = np.asarray(metrics["episode/count"])
    fault = np.asarray(metrics["fault/flag"])
    seconds = time.perf_counter() - start
    ret = np.asarray(metrics["episode/return"], np.float64)[:, :need]
    idx = np.arange(need)[None, :]
    ret = np.where(idx < count[:, None], ret, np.nan)
    shape = (len(family.settings), seeds)
    timing = dict(
        family_seconds=round(seconds, 1),
        first_chunk_seconds=round(first_chunk, 1),
        chunks_run=result.chunks_run,
        resumed_from=result.resumed_from,
    )
    return ret.reshape(shape + (need,)), fault.reshape(shape), timing


def summarize(returns, faulted):
    """Per-seed final (last 10 % of episodes) and AUC (all episodes) returns."""
    num = returns.shape[-1]
    last = max(1, math.ceil(0.1 * num))
    complete = ~np.any(np.isnan(returns), axis=-1)  # frozen learners excluded
    filled = np.where(complete[..., None], returns, 0.0)
    final = np.where(complete, filled[..., -last:].mean(axis=-1), np.nan)
    auc = np.where(complete, filled.mean(axis=-1), np.nan)
    return final, auc, complete


def _mean_std(x):
    x = x[np.isfinite(x)]
    if x.size == 0:
        return math.nan, math.nan
    return float(x.mean()), float(x.std(ddof=1)) if x.size > 1 else 0.0


def _fmt(mean, std):
    return "—" if math.isnan(mean) else f"{mean:.1f} ± {std:.1f}"


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--env", choices=("octopus", "cheetah"), default="octopus")
    p.add_argument("--size", choices=tuple(SIZES), default="small")
    p.add_argument("--seeds", type=int, help="seeds per setting")
    p.add_argument("--episodes", type=int, help="octopus: episodes per learner")
    p.add_argument("--env-steps", type=int, help="cheetah: env steps per learner")
    p.add_argument("--comp-steps", type=int, help="replay steps per env step")
    p.add_argument("--chunk-steps", type=int, help="env steps per jitted call")
    p.add_argument(
        "--methods", nargs="+", help="only these families (paper, adam, dog, ...)"
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", help="output folder (default runs/optimizers-ENV-SIZE)")
    p.add_argument(
        "--programs",
        choices=("mixed", "separate"),
        help="optax settings in one program (mixed) or one per method; default:"
        " mixed on a GPU (launch-bound: the mixture is almost free), separate on"
        " a CPU (compute-bound: every learner would pay for every method)",
    )
    p.add_argument("--ckpt-dir", help="checkpoints (default OUT/ckpt); rerun resumes")
    args = p.parse_args(argv)
    if args.programs is None:
        args.programs = "mixed" if jax.default_backend() == "gpu" else "separate"
    size = SIZES[args.size]
    args.seeds = args.seeds or size["seeds"]
    args.episodes = args.episodes or size["episodes"]
    args.env_steps = args.env_steps or size["env_steps"]
    args.chunk_steps = args.chunk_steps or size["chunk_steps"]
    out = pathlib.Path(args.out or f"runs/optimizers-{args.env}-{args.size}")
    out.mkdir(parents=True, exist_ok=True)
    args.ckpt_dir = args.ckpt_dir or str(out / "ckpt")

    def log(msg):
        print(msg, flush=True)

    config = build_config(args, size)
    fams = families(size["sgd"], size["adam"], mixed=args.programs == "mixed")
    if args.methods:
        fams = [f for f in fams if f.name in args.methods]
    log(
        f"{args.env} ({args.size}): {args.seeds} seeds, comp_steps "
        f"{config.comp_steps}, device {jax.devices()[0].device_kind},"
        f" {sum(len(f.settings) for f in fams)} settings in {len(fams)} programs"
    )
    rows, curves, best = [], [], {}
    wall = time.perf_counter()
    for fam in fams:
        returns, faulted, timing = run_family(config, fam, args.seeds, args, log)
        final, auc, complete = summarize(returns, faulted)
        for i, s in enumerate(fam.settings):
            f_mean, f_std = _mean_std(final[i])
            a_mean, a_std = _mean_std(auc[i])
            rows.append(
                dict(
                    method=s.method,
                    setting=s.label,
                    learning_rate="" if s.use_fixed_point else s.learning_rate,
                    grid_size=grid_size(s.method, fams),
                    seeds=args.seeds,
                    frozen=int(faulted[i].sum()),
                    incomplete=int((~complete[i]).sum()),
                    final_mean=f_mean,
                    final_std=f_std,
                    auc_mean=a_mean,
                    auc_std=a_std,
                    episodes=returns.shape[-1],
                    **timing,
                )
            )
            for k in range(args.seeds):
                for e, r in enumerate(returns[i, k]):
                    if np.isfinite(r):
                        curves.append((s.label, k, e, float(r)))
            # Best setting of a method: highest mean AUC over complete seeds.
            prev = best.get(s.method)
            if not math.isnan(a_mean) and (prev is None or a_mean > prev[0]):
                best[s.method] = (a_mean, s.label, returns[i])
    wall = time.perf_counter() - wall

    fields = list(rows[0])
    with open(out / "summary.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=fields)
        w.writeheader()
        w.writerows(rows)
    with open(out / "curves.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(("setting", "seed", "episode", "return"))
        w.writerows(curves)

    lines = [
        f"{args.env}, size {args.size}: {args.seeds} seeds, "
        f"{returns.shape[-1]} episodes per learner, comp_steps {config.comp_steps};"
        f" {jax.devices()[0].device_kind} ({platform.machine()}),"
        f" {datetime.date.today()}, wall {wall / 60:.1f} min.",
        "",
        "| method | setting | grid size | final return | AUC return | frozen |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        star = "**" if best.get(r["method"], (None, None))[1] == r["setting"] else ""
        lines.append(
            f"| {r['method']} | {star}{r['setting']}{star} | {r['grid_size']} |"
            f" {_fmt(r['final_mean'], r['final_std'])} |"
            f" {_fmt(r['auc_mean'], r['auc_std'])} | {r['frozen']}/{r['seeds']} |"
        )
    lines += [
        "",
        "final = mean return of the last 10 % of the episodes, AUC = mean return"
        " over all episodes; mean ± std over seeds (frozen learners excluded);"
        " bold = the method's best setting by AUC.",
    ]
    (out / "summary.md").write_text("\n".join(lines) + "\n")

    fig = Figure(figsize=(8, 5))
    ax = fig.subplots()
    for method, (_, label, ret) in best.items():
        ok = ~np.any(np.isnan(ret), axis=-1)
        mean = ret[ok].mean(axis=0)
        std = ret[ok].std(axis=0)
        x = np.arange(mean.shape[0])
        (line,) = ax.plot(x, mean, label=f"{label} ({grid_size(method, fams)})")
        ax.fill_between(x, mean - std, mean + std, color=line.get_color(), alpha=0.1)
    ax.set_xlabel("episode")
    ax.set_ylabel("return (mean over seeds, ±1 std)")
    ax.set_title(f"ACER on {args.env}: best setting per method (grid size)")
    ax.legend(fontsize="small")
    fig.tight_layout()
    fig.savefig(out / "returns.png", dpi=120)
    log("\n".join(lines))
    log(f"wrote {out}/summary.csv, summary.md, curves.csv, returns.png")


if __name__ == "__main__":
    main()
