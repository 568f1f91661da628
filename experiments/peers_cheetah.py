"""Brax's own PPO and SAC on our half-cheetah, next to the fixed-point learner.

Runs ``brax.training.agents.ppo.train`` / ``sac.train`` on exactly the
environment ``experiments/cheetah.py`` gives our learner:
``HalfCheetah.from_time_scale(T, solver_iterations=4, ls_iterations=8)``
behind brax's ``Env`` interface (``acerjax.peers.BraxHalfCheetah``; brax's
``halfcheetah`` model, observation and reward; ``--time-scale brax``: 0.05 s,
1000-step episodes, ``paper``: 0.02 s, 250-step episodes, which sets brax's
``episode_length``; ``--backend``: MJX or the C engine), and records brax's
evaluation return (``eval/episode_reward`` and its std over
``num_eval_envs`` episodes) against environment steps and wall clock at each
of ``num_evals`` points. brax 0.14.2 calls ``jax.device_put_replicated``, gone
in jax >= 0.10; ``acerjax.peers.compat`` installs a shim only when it is
missing.

Hyperparameters (``acerjax.peers.brax_agents.PUBLISHED``), from brax's
training colab, ``notebooks/training.ipynb``, dict ``train_fn``
(https://github.com/google/brax/blob/main/notebooks/training.ipynb):

- PPO = ``train_fn['halfcheetah']``: num_timesteps 5e7, num_evals 20,
  reward_scaling 1, episode_length 1000, normalize_observations, action_repeat
  1, unroll_length 20, num_minibatches 32, num_updates_per_batch 8,
  discounting 0.95, learning_rate 3e-4, entropy_cost 1e-3, num_envs 2048,
  batch_size 512, seed 3.
- SAC: the colab publishes no half-cheetah SAC setting; we take its
  ``train_fn['hopper']`` (sac.train): reward_scaling 30, discounting 0.997,
  learning_rate 6e-4, num_envs 128, batch_size 512, grad_updates_per_step 64,
  max_replay_size 2^20, min_replay_size 8192, max_devices_per_host 1, seed 1.

Both with brax's default networks. ``--timesteps`` and ``--num-evals`` replace
the colab's budget; ``--set KEY=VALUE`` changes anything else.

GPU, one method per invocation (each inside a 10-minute limit: the time budget
stops brax after the first evaluation past 480 s, and the CSV is rewritten
after every evaluation, so even a killed run leaves its curve):

    python experiments/peers_cheetah.py --method ppo --timesteps 5000000 \
        --out $OUT/peers
    python experiments/peers_cheetah.py --method sac --timesteps 400000 \
        --out $OUT/peers
    python experiments/peers_cheetah.py --plot-only --out $OUT/peers \
        --ours docs/results/cheetah_curves.csv

Reference throughput on an H100 (measured with such a shim): PPO
~57k env steps/s, SAC ~4.5k env steps/s, so 5e6 PPO steps and 4e5 SAC steps
are ~1.5 min of training each plus compilation and evaluations. PPO rounds
up: it runs ``num_evals - 1`` epochs of whole training steps of
512 * 20 * 32 = 327,680 env steps, so ``--timesteps 5000000`` gives 19 x
327,680 = 6.2e6 steps.

CPU smoke (shrunk sizes; nearly all of its time is compilation: 11 min on a
loaded 2-core machine with a cold compilation cache, 3 min with a warm one):

    python experiments/peers_cheetah.py --size tiny --method both --out /tmp/peers_tiny

Outputs in ``--out``: ``peers_cheetah_curves.csv`` (method, seed, env_steps,
wall_clock_s, eval_return, eval_return_std, train_walltime_s,
eval_walltime_s, training_sps), ``peers_cheetah_summary.json`` (device, date,
versions, hyperparameters, environment, per run) and
``peers_cheetah.png`` (eval return vs env steps and vs wall clock; our
fixed-point learner's mean training-episode return from ``--ours`` on the
env-steps panel when that file exists).
"""

from __future__ import annotations

import argparse
import ast
import json
import pathlib
import sys

from acerjax.envs.cheetah import BACKENDS, TIME_SCALES
from acerjax.peers import (
    METHODS,
    PeerRun,
    brax_cheetah,
    describe,
    env_settings,
    merge_curves_csv,
    merge_summary,
    peer_hyperparameters,
    plot_peer_curves,
    read_ours,
    read_peer_curves,
    run_peer,
    run_record,
    save_figure,
)

CSV_NAME = "peers_cheetah_curves.csv"
JSON_NAME = "peers_cheetah_summary.json"
FIGURE_NAME = "peers_cheetah.png"


def _parse_set(items: list[str]) -> dict:
    """``["num_envs=256", "deterministic_eval=True"]`` → typed dict."""
    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep:
            raise SystemExit(f"--set wants KEY=VALUE, got {item!r}")
        try:
            out[key] = ast.literal_eval(value)
        except (ValueError, SyntaxError):
            out[key] = value
    return out


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--method", choices=(*METHODS, "both"), default="both")
    p.add_argument("--size", choices=("published", "tiny"), default="published")
    p.add_argument("--timesteps", type=int, help="brax num_timesteps")
    p.add_argument("--num-evals", type=int, help="brax num_evals (default 20)")
    p.add_argument("--seed", type=int, help="brax seed (default: the colab's)")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="any other brax train argument or network size (Python literal)",
    )
    p.add_argument("--solver-iterations", type=int, default=4)
    p.add_argument("--ls-iterations", type=int, default=8)
    p.add_argument("--time-scale", choices=sorted(TIME_SCALES), default="brax")
    p.add_argument(
        "--backend", choices=BACKENDS, default="auto", help="auto: C engine on CPU"
    )
    p.add_argument(
        "--time-budget-s",
        type=float,
        default=480.0,
        help="stop after the first evaluation past this (0: no budget)",
    )
    p.add_argument("--out", default="runs/peers-cheetah")
    p.add_argument(
        "--ours",
        default="docs/results/cheetah_curves.csv",
        help="our sweep's curves CSV (drawn if it exists)",
    )
    p.add_argument("--ours-smooth", type=int, default=1, help="episodes")
    p.add_argument("--plot-only", action="store_true")
    return p


def _plot(out: pathlib.Path, ours_path: str, ours_smooth: int) -> pathlib.Path | None:
    csv_path = out / CSV_NAME
    if not csv_path.exists():
        print(f"no {csv_path}: nothing to plot")
        return None
    rows = read_peer_curves(csv_path)
    ours = read_ours(ours_path, smooth=ours_smooth)
    title = "brax PPO / SAC on the MJX half-cheetah"
    summary = out / JSON_NAME
    if summary.exists():
        runs = json.loads(summary.read_text())["runs"].values()
        devices = sorted({f"{r['device']} {r['date_utc'][:10]}" for r in runs})
        title += " — " + "; ".join(devices)
    path = save_figure(plot_peer_curves(rows, ours, title=title), out / FIGURE_NAME)
    print(f"figure: {path}" + ("" if ours else f" (no {ours_path}: peers only)"))
    return path


def main(argv: list[str] | None = None) -> None:
    args = _parser().parse_args(argv)
    out = pathlib.Path(args.out)
    if args.plot_only:
        _plot(out, args.ours, args.ours_smooth)
        return
    overrides = _parse_set(args.set)
    for flag, key in (
        ("timesteps", "num_timesteps"),
        ("num_evals", "num_evals"),
        ("seed", "seed"),
    ):
        if getattr(args, flag) is not None:
            overrides[key] = getattr(args, flag)
    budget = args.time_budget_s if args.time_budget_s > 0 else None
    command = [sys.executable, *sys.argv] if argv is None else ["main", *argv]
    # The episode is the time scale's unless --set episode_length=... says.
    overrides.setdefault("episode_length", TIME_SCALES[args.time_scale].max_steps)
    methods = METHODS if args.method == "both" else (args.method,)
    for method in methods:
        hp = peer_hyperparameters(method, size=args.size, overrides=overrides)
        env = brax_cheetah(
            args.solver_iterations, args.ls_iterations, args.time_scale, args.backend
        )
        seed = int(hp["seed"])
        # An entry before training, so a killed run still says what it was.
        pending = PeerRun(method, seed, (), dict(hp), env_settings(env), False, 0.0)
        started = run_record(pending, command=command, status="started")
        merge_summary(out / JSON_NAME, started)
        print(f"{method}: {hp}", flush=True)

        def on_point(points, method=method, seed=seed):
            merge_curves_csv(out / CSV_NAME, method, seed, points)
            p = points[-1]
            print(
                f"  {method} {p.env_steps:>9d} steps  {p.wall_clock_s:7.1f} s  "
                f"eval return {p.eval_return:9.2f} ± {p.eval_return_std:.2f}",
                flush=True,
            )

        run = run_peer(method, env, hp, time_budget_s=budget, on_point=on_point)
        merge_curves_csv(out / CSV_NAME, method, seed, run.points)
        merge_summary(out / JSON_NAME, run_record(run, command=command))
        if run.stopped_early:
            print(f"  {method}: stopped by the {budget} s time budget")
    if (out / CSV_NAME).exists():  # brax calls progress_fn only if num_evals > 0
        print(describe(read_peer_curves(out / CSV_NAME)))
    _plot(out, args.ours, args.ours_smooth)


if __name__ == "__main__":
    main()
