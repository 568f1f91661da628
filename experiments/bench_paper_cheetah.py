"""The paper's half-cheetah: control steps per second at batch 1, 50 and 4096.

    python experiments/bench_paper_cheetah.py                   # 1 50 4096, both
    python experiments/bench_paper_cheetah.py --physics xla --batches 1 50
    python experiments/bench_paper_cheetah.py --json out.json --deadline 220
    python experiments/bench_paper_cheetah.py --long   # 10⁵ random-action steps

Every batch size is timed with each ``--physics`` in the same run: ``xla``
(the port's event loop, the reference) and ``pallas`` (the fused control
step, one kernel launch per batched step, :mod:`acerjax.kernels.paper_cheetah_step`;
off a GPU it runs in Pallas interpret mode, which says nothing about speed).
A row gives the time per batched control step, environment steps per
second and the compile time, apart. After the timing rows, ``--agreement``
steps one batch of warmed-up states once with both physics and reports
their largest difference (rounding only: the GPU's FMAs and libdevice
``asin``/``acos``/``atan`` differ from the CPU's).

``vmap(env.step)`` over a batch of environments inside one ``lax.scan`` of
control steps with i.i.d. U(−1, 1) actions (the recorded ``random_s*``
sequences' distribution), float64, compiled once per batch size and timed
over ``--repeats`` calls on the current JAX backend, from states that have
already run ``--warmup`` steps (the start pose is a fall, not a gait). A
batch runs ``min(--steps, --work / batch)`` steps (at least ``--min-steps``),
so large batches stay short.

Under ``vmap`` the event loop of a step (one chain solve per trip: sub-steps,
halvings, contact and limit events, the active-set iterations) runs until the
slowest environment of the batch is done: the ``solves`` columns give the
mean over environments and the mean over steps of the batch's maximum, whose
ratio is the work a batch does per useful solve (the fused kernel's
programs run their own trips, so there the batch maximum bounds the launch's
length, not every environment's work). The ``x dotRL`` column divides by
:data:`DOTRL_STEPS_PER_S`, a figure from outside this script (see there).

``--deadline`` (s, default 330: the default rows finish inside 8 minutes
on an H100, compiles included) bounds the whole run: a row that would start
after it is skipped (listed in the JSON), and so is ``--agreement``.

``--long``: ``--long-steps`` control steps of U(−1, 1) actions spread over
``--long-batch`` environments in 500-step episodes from dotRL's start (a
reset after each), counting bad states (NaN/inf/|s| > 10⁶), capped loops and
non-finite observations or rewards.
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import jax

jax.config.update("jax_enable_x64", True)  # before anything is traced

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from acerjax.envs.paper_cheetah import PaperHalfCheetah  # noqa: E402
from acerjax.envs.paper_cheetah.walker import control_step  # noqa: E402

# External, not measured by this script: dotRL's C# simulator (HalfCheetah.cs,
# Mono, one thread) on the 2-core CPU that recorded tests/data/halfcheetah_dotrl,
# as noted with those recordings. Only the "x dotRL" column uses it.
DOTRL_STEPS_PER_S = 1250.0
DOTRL_SOURCE = (
    "external, not measured here: dotRL's C# simulator under Mono, one thread, "
    "2-core CPU (noted with tests/data/halfcheetah_dotrl)"
)
PHYSICS = ("pallas", "xla")


def make_rollout(env: PaperHalfCheetah, batch: int, steps: int):
    """``rollout(states, key) -> (states, stats)``: ``steps`` vmapped steps.

    ``stats``: sums over steps of the batch's mean and max chain solves, its
    mean sub-steps, events and halvings, the count of bad or capped steps and
    the sum of rewards.
    """
    params = env.default_params
    step = jax.vmap(env.step, in_axes=(None, 0, 0, None))

    def env_step(states, key):
        actions = jax.random.uniform(key, (batch, 6), jnp.float64, -1.0, 1.0)
        _, states, reward, terminated, _, info = step(key, states, actions, params)
        per_step = {
            "solves_mean": info["solves"].mean(),
            "solves_max": info["solves"].max().astype(jnp.float64),
            "substeps_mean": info["substeps"].mean(),
            "events_mean": info["events"].mean(),
            "halvings_mean": info["halvings"].mean(),
            "bad": terminated.sum(),
            "capped": info["capped"].sum(),
            "reward": reward.sum(),
        }
        return states, per_step

    @jax.jit
    def rollout(states, key):
        states, per_step = jax.lax.scan(env_step, states, jax.random.split(key, steps))
        return states, jax.tree.map(jnp.sum, per_step)

    return rollout


def bench(
    batch: int, steps: int, warmup: int, repeats: int, physics: str = "xla"
) -> tuple[dict, object]:
    """Times ``steps`` control steps of ``batch`` environments.

    Returns ``(row, states)``: the result row and the warmed-up states the
    timing started from.
    """
    env = PaperHalfCheetah(physics=physics)
    params = env.default_params
    keys = jax.random.split(jax.random.key(0), batch)
    _, states = jax.jit(jax.vmap(env.reset, in_axes=(0, None)))(keys, params)
    rollout = make_rollout(env, batch, steps)
    t0 = time.perf_counter()
    compiled = rollout.lower(states, jax.random.key(1)).compile()
    compile_s = time.perf_counter() - t0
    # Warm-up calls, at most about twice the timed work for a large batch
    # (--warmup 0: none, the timing starts from dotRL's start pose).
    calls = min(-(-warmup // steps), max(1, (2 * 20_000) // (batch * steps)))
    for w in range(calls):
        states, _ = jax.block_until_ready(compiled(states, jax.random.key(100 + w)))
    start_states = states
    times, totals = [], None
    for r in range(repeats):
        t0 = time.perf_counter()
        _, stats = jax.block_until_ready(compiled(states, jax.random.key(2 + r)))
        times.append(time.perf_counter() - t0)
        totals = jax.device_get(stats)
    best = min(times)
    per_step = {k: float(v) / steps for k, v in totals.items()}
    row = {
        "physics": physics,
        "batch": batch,
        "steps": steps,
        "compile_s": compile_s,
        "best_s": best,
        "ms_per_batched_step": 1e3 * best / steps,
        "steps_per_s": batch * steps / best,
        "us_per_env_step": 1e6 * best / (batch * steps),
        "solves_mean": per_step["solves_mean"],
        "solves_batch_max": per_step["solves_max"],
        "substeps_mean": per_step["substeps_mean"],
        "events_mean": per_step["events_mean"],
        "halvings_mean": per_step["halvings_mean"],
        "bad_steps": int(totals["bad"]),
        "capped_steps": int(totals["capped"]),
        "reward_per_step": float(totals["reward"]) / (batch * steps),
    }
    return row, start_states


def agreement(states) -> dict:
    """One control step of ``states`` with both physics: their differences.

    Float64 max |difference| of positions, velocities and accelerations,
    and the fraction of environments whose flags and event counts agree.
    """
    from acerjax.kernels.paper_cheetah_step import control_step as fused

    env = PaperHalfCheetah()
    walkers = states.walker
    batch = walkers.pos.shape[0]
    actions = jax.random.uniform(jax.random.key(7), (batch, 6), jnp.float64, -1, 1)
    control = env.default_params.control
    out = {}
    for name, step in (("xla", control_step), ("pallas", fused)):
        t0 = time.perf_counter()
        fn = jax.jit(jax.vmap(step, in_axes=(0, 0, None)))
        out[name] = jax.device_get(fn(walkers, actions, control))
        out[f"{name}_s"] = time.perf_counter() - t0
    (ws, wi), (gs, gi) = out["xla"], out["pallas"]

    def max_diff(field):
        return float(np.abs(getattr(ws, field) - getattr(gs, field)).max())

    same_flags = (np.asarray(ws.is_standing) == np.asarray(gs.is_standing)).all(1) & (
        np.asarray(ws.arc_activity) == np.asarray(gs.arc_activity)
    ).all(1)
    same_counts = (np.asarray(wi.solves) == np.asarray(gi.solves)) & (
        np.asarray(wi.events) == np.asarray(gi.events)
    )
    return {
        "batch": batch,
        "max_abs_pos": max_diff("pos"),
        "max_abs_vel": max_diff("vel"),
        "max_abs_acc": max_diff("acc"),
        "same_flags": float(same_flags.mean()),
        "same_solves_and_events": float(same_counts.mean()),
        "capped_xla": int(np.asarray(wi.capped).sum()),
        "capped_pallas": int(np.asarray(gi.capped).sum()),
        "compile_and_run_s": {"xla": out["xla_s"], "pallas": out["pallas_s"]},
    }


def long_run(total: int, batch: int, chunk: int, deadline: float | None) -> dict:
    """Random-action episodes; counts bad states, capped steps, non-finite values."""
    env = PaperHalfCheetah()
    params = env.default_params
    step = jax.vmap(env.step, in_axes=(None, 0, 0, None))
    reset = jax.vmap(env.reset, in_axes=(0, None))

    @jax.jit
    def run_chunk(states, key):
        def env_step(states, key_t):
            actions = jax.random.uniform(key_t, (batch, 6), jnp.float64, -1.0, 1.0)
            obs, states, reward, terminated, truncated, info = step(
                key_t, states, actions, params
            )
            _, fresh = reset(jax.random.split(key_t, batch), params)
            done = terminated | truncated
            states = jax.tree.map(
                lambda a, b: jnp.where(
                    done.reshape((batch,) + (1,) * (a.ndim - 1)), a, b
                ),
                fresh,
                states,
            )
            stats = {
                "bad": terminated.sum(),
                "capped": info["capped"].sum(),
                "nonfinite": (~jnp.isfinite(obs).all(1) | ~jnp.isfinite(reward)).sum(),
                "episodes": done.sum(),
                "max_abs_obs": jnp.abs(obs).max(),
            }
            return states, stats

        states, stats = jax.lax.scan(env_step, states, jax.random.split(key, chunk))
        summed = {k: v.sum() for k, v in stats.items() if k != "max_abs_obs"}
        return states, summed | {"max_abs_obs": stats["max_abs_obs"].max()}

    _, states = reset(jax.random.split(jax.random.key(0), batch), params)
    totals = {"bad": 0, "capped": 0, "nonfinite": 0, "episodes": 0, "max_abs_obs": 0.0}
    start, done_steps, key = time.perf_counter(), 0, jax.random.key(1)
    while done_steps < total:
        if deadline is not None and time.perf_counter() - start > deadline:
            break
        key, key_chunk = jax.random.split(key)
        states, stats = jax.device_get(run_chunk(states, key_chunk))
        for k in ("bad", "capped", "nonfinite", "episodes"):
            totals[k] += int(stats[k])
        totals["max_abs_obs"] = max(totals["max_abs_obs"], float(stats["max_abs_obs"]))
        done_steps += batch * chunk
        print(f"  {done_steps:>8d} steps: {totals}", flush=True)
    return totals | {
        "control_steps": done_steps,
        "batch": batch,
        "wall_s": time.perf_counter() - start,
    }


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batches", type=int, nargs="+", default=[1, 50, 4096])
    parser.add_argument("--physics", nargs="+", choices=PHYSICS, default=list(PHYSICS))
    parser.add_argument("--steps", type=int, default=200, help="most steps per call")
    parser.add_argument(
        "--work", type=int, default=20_000, help="environment steps per call"
    )
    parser.add_argument("--min-steps", type=int, default=5)
    parser.add_argument("--warmup", type=int, default=50, help="steps before timing")
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--deadline", type=float, default=330.0, help="seconds")
    parser.add_argument(
        "--agreement",
        type=int,
        default=50,
        help="batch whose warmed-up states both physics step once (0: none)",
    )
    parser.add_argument("--json", type=str, default=None, help="write results here")
    parser.add_argument("--long", action="store_true", help="10⁵ random steps")
    parser.add_argument("--long-steps", type=int, default=100_000)
    parser.add_argument("--long-batch", type=int, default=100)
    parser.add_argument("--long-chunk", type=int, default=100)
    args = parser.parse_args(argv)

    start = time.perf_counter()
    device = jax.devices()[0]
    print(
        f"backend {jax.default_backend()}, device {device.device_kind}, "
        f"jax {jax.__version__}, {platform.node()}"
    )
    results = {
        "device": device.device_kind,
        "backend": jax.default_backend(),
        "jax": jax.__version__,
        "dotrl_steps_per_s": {"value": DOTRL_STEPS_PER_S, "source": DOTRL_SOURCE},
        "rows": [],
        "skipped": [],
    }
    if args.long:
        results["long"] = long_run(
            args.long_steps, args.long_batch, args.long_chunk, args.deadline
        )
        print(json.dumps(results["long"], indent=1))
        args.batches = []
    else:
        print(
            f"{'physics':>7} {'batch':>6} {'steps':>6} {'compile s':>10} "
            f"{'ms/step':>9} {'steps/s':>10} {'us/env step':>11} {'x dotRL':>8} "
            f"{'solves':>7} {'batch max':>9}"
        )
    warmed = {}
    for batch in args.batches:
        for physics in args.physics:
            if time.perf_counter() - start > args.deadline:
                results["skipped"].append({"physics": physics, "batch": batch})
                print(f"{physics:>7} {batch:6d}  skipped: past the deadline")
                continue
            steps = int(np.clip(args.work // batch, args.min_steps, args.steps))
            row, states = bench(batch, steps, args.warmup, args.repeats, physics)
            warmed[batch] = states
            results["rows"].append(row)
            print(
                f"{physics:>7} {batch:6d} {steps:6d} {row['compile_s']:10.1f} "
                f"{row['ms_per_batched_step']:9.3f} {row['steps_per_s']:10.0f} "
                f"{row['us_per_env_step']:11.2f} "
                f"{row['steps_per_s'] / DOTRL_STEPS_PER_S:8.1f} "
                f"{row['solves_mean']:7.1f} {row['solves_batch_max']:9.1f}",
                flush=True,
            )
            _write(args.json, results | {"wall_s": time.perf_counter() - start})
    if args.agreement and not args.long:
        if time.perf_counter() - start > args.deadline:
            results["skipped"].append({"agreement": args.agreement})
            print("agreement skipped: past the deadline")
        elif args.agreement in warmed:
            results["agreement"] = agreement(warmed[args.agreement])
            print("agreement (one step, xla vs pallas):", results["agreement"])
    results["wall_s"] = time.perf_counter() - start
    _write(args.json, results)
    return results


def _write(path: str | None, results: dict) -> None:
    """Writes the JSON after every row, so a killed run keeps its rows."""
    if path:
        with open(path, "w") as f:
            json.dump(results, f, indent=1)


if __name__ == "__main__":
    main()
