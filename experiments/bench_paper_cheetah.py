"""The paper's half-cheetah: control steps per second at batch 1, 50 and 4096.

    python experiments/bench_paper_cheetah.py                   # 1 50 4096
    python experiments/bench_paper_cheetah.py --batches 1 50 --steps 100
    python experiments/bench_paper_cheetah.py --json out.json --deadline 220

``vmap(env.step)`` over a batch of environments inside one ``lax.scan`` of
control steps with i.i.d. U(−1, 1) actions (the recorded ``random_s*``
sequences' distribution), float64, compiled once per batch size and timed
over ``--repeats`` calls on the current JAX backend, from states that have
already run ``--warmup`` steps (the start pose is a fall, not a gait). A
batch runs ``min(--steps, --work / batch)`` steps (at least 5), so large
batches stay short.

Under ``vmap`` the event loops of a step (sub-steps, halvings, contact and
limit events, the active-set iterations) run until the slowest environment of
the batch is done: the ``substeps`` columns give the mean over environments
and the mean over steps of the batch's maximum, whose ratio is the work a
batch does per useful sub-step. dotRL's C# simulator runs ≈ 1,250 control
steps per second single-threaded (Mono, 2-core machine).

``--deadline`` (s) bounds the whole run: a batch that would start after it
is skipped (listed in the JSON).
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

CSHARP_STEPS_PER_S = 1250.0  # dotRL under Mono, one thread, 2-core machine


def make_rollout(env: PaperHalfCheetah, batch: int, steps: int):
    """``rollout(states, key) -> (states, stats)``: ``steps`` vmapped steps.

    ``stats``: sums over steps of the batch's mean and max sub-steps, events
    and halvings, the count of bad or capped steps and the sum of rewards.
    """
    params = env.default_params
    step = jax.vmap(env.step, in_axes=(None, 0, 0, None))

    def env_step(states, key):
        actions = jax.random.uniform(key, (batch, 6), jnp.float64, -1.0, 1.0)
        _, states, reward, terminated, _, info = step(key, states, actions, params)
        per_step = {
            "substeps_mean": info["substeps"].mean(),
            "substeps_max": info["substeps"].max().astype(jnp.float64),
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


def bench(batch: int, steps: int, warmup: int, repeats: int) -> dict:
    """Times ``steps`` control steps of ``batch`` environments; a result row."""
    env = PaperHalfCheetah()
    params = env.default_params
    keys = jax.random.split(jax.random.key(0), batch)
    _, states = jax.jit(jax.vmap(env.reset, in_axes=(0, None)))(keys, params)
    rollout = make_rollout(env, batch, steps)
    t0 = time.perf_counter()
    compiled = rollout.lower(states, jax.random.key(1)).compile()
    compile_s = time.perf_counter() - t0
    for w in range(max(1, -(-warmup // steps))):  # also the first-call warm-up
        states, _ = jax.block_until_ready(compiled(states, jax.random.key(100 + w)))
    times, totals = [], None
    for r in range(repeats):
        t0 = time.perf_counter()
        _, stats = jax.block_until_ready(compiled(states, jax.random.key(2 + r)))
        times.append(time.perf_counter() - t0)
        totals = jax.device_get(stats)
    best = min(times)
    per_step = {k: float(v) / steps for k, v in totals.items()}
    return {
        "batch": batch,
        "steps": steps,
        "compile_s": compile_s,
        "best_s": best,
        "steps_per_s": batch * steps / best,
        "us_per_env_step": 1e6 * best / (batch * steps),
        "substeps_mean": per_step["substeps_mean"],
        "substeps_batch_max": per_step["substeps_max"],
        "events_mean": per_step["events_mean"],
        "halvings_mean": per_step["halvings_mean"],
        "bad_steps": int(totals["bad"]),
        "capped_steps": int(totals["capped"]),
        "reward_per_step": float(totals["reward"]) / (batch * steps),
    }


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batches", type=int, nargs="+", default=[1, 50, 4096])
    parser.add_argument("--steps", type=int, default=200, help="most steps per call")
    parser.add_argument(
        "--work", type=int, default=20_000, help="environment steps per call"
    )
    parser.add_argument("--warmup", type=int, default=50, help="steps before timing")
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--deadline", type=float, default=None, help="seconds")
    parser.add_argument("--json", type=str, default=None, help="write results here")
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
        "csharp_steps_per_s": CSHARP_STEPS_PER_S,
        "rows": [],
        "skipped": [],
    }
    print(
        f"{'batch':>6} {'steps':>6} {'compile s':>10} {'call s':>8} {'steps/s':>10} "
        f"{'us/step':>9} {'x C#':>7} {'substeps':>9} {'batch max':>9}"
    )
    for batch in args.batches:
        if args.deadline is not None and time.perf_counter() - start > args.deadline:
            results["skipped"].append(batch)
            print(f"{batch:6d}  skipped: past the {args.deadline:.0f} s deadline")
            continue
        steps = int(np.clip(args.work // batch, 5, args.steps))
        row = bench(batch, steps, args.warmup, args.repeats)
        results["rows"].append(row)
        print(
            f"{batch:6d} {steps:6d} {row['compile_s']:10.1f} {row['best_s']:8.3f} "
            f"{row['steps_per_s']:10.0f} {row['us_per_env_step']:9.1f} "
            f"{row['steps_per_s'] / CSHARP_STEPS_PER_S:7.2f} "
            f"{row['substeps_mean']:9.2f} {row['substeps_batch_max']:9.2f}",
            flush=True,
        )
    results["wall_s"] = time.perf_counter() - start
    if args.json:
        with open(args.json, "w") as f:
            json.dump(results, f, indent=1)
    return results


if __name__ == "__main__":
    main()
