"""Octopus-arm throughput: control steps per second, and a long stability run.

    python experiments/bench_octopus.py            # batches 1 64 4096, f32 + f64
    python experiments/bench_octopus.py --batches 1 64 --steps 100 --dtypes float32
    python experiments/bench_octopus.py --long     # 10⁶ random-activation steps

Throughput: ``vmap(env.step)`` over a batch of environments inside one
``lax.scan`` of ``--steps`` control steps (random discrete actions, no resets),
compiled once, timed over ``--repeats`` calls on the current JAX backend. One
control step = 25 RK4 substeps = 100 force evaluations.

``--long``: ``--long-steps`` control steps of i.i.d. U(0, 1) activations spread
over ``--long-batch`` arms, checked for non-finite values and compartment areas.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import platform
import time

import jax
import jax.numpy as jnp
import numpy as np

from acerjax.envs.octopus import OctopusArm, compartment_areas, physics_step


def _make_rollout(env, params, batch: int, steps: int):
    step = jax.vmap(env.step, in_axes=(None, 0, 0, None))

    @jax.jit
    def rollout(state, key):
        def env_step(state, key_t):
            actions = jax.random.randint(key_t, (batch,), 0, env.action_space.n)
            _, state, reward, *_ = step(key_t, state, actions, params)
            return state, reward.sum()

        state, rewards = jax.lax.scan(env_step, state, jax.random.split(key, steps))
        return state, rewards.sum()

    return rollout


def bench_throughput(batch: int, steps: int, dtype: str, repeats: int, unroll: int):
    """Time ``steps`` control steps of ``batch`` environments; returns a row dict."""
    x64 = jax.enable_x64(True) if dtype == "float64" else contextlib.nullcontext()
    with x64:
        env = OctopusArm()
        params = env.default_params.replace(substep_unroll=unroll)
        keys = jax.random.split(jax.random.key(0), batch)
        _, state = jax.jit(jax.vmap(env.reset, in_axes=(0, None)))(keys, params)
        assert state.positions.dtype == jnp.dtype(dtype)
        rollout = _make_rollout(env, params, batch, steps)
        t0 = time.perf_counter()
        compiled = rollout.lower(state, jax.random.key(1)).compile()
        compile_s = time.perf_counter() - t0
        jax.block_until_ready(compiled(state, jax.random.key(1)))  # warm-up
        times = []
        for r in range(repeats):
            t0 = time.perf_counter()
            jax.block_until_ready(compiled(state, jax.random.key(2 + r)))
            times.append(time.perf_counter() - t0)
    best = min(times)
    return {
        "dtype": dtype,
        "batch": batch,
        "steps": steps,
        "unroll": unroll,
        "compile_s": compile_s,
        "best_s": best,
        "steps_per_s": batch * steps / best,
    }


def long_run(total_steps: int, batch: int, chunk: int, seed: int = 0):
    """Random-activation rollouts; counts non-finite values, tracks area range."""
    env = OctopusArm(actions="continuous")
    params = env.default_params
    pos0 = jnp.broadcast_to(
        jnp.asarray(env.reset_to(params, jnp.zeros(2))[1].positions), (batch, 22, 2)
    )
    step = jax.vmap(physics_step, in_axes=(None, 0, 0, 0))

    @jax.jit
    def run_chunk(pos, vel, key):
        def control_step(carry, key_t):
            pos, vel, stats = carry
            act = jax.random.uniform(key_t, (batch, 30))
            pos, vel = step(params, pos, vel, act)
            areas = jax.vmap(compartment_areas)(pos)
            bad = ~(jnp.isfinite(pos).all((1, 2)) & jnp.isfinite(vel).all((1, 2)))
            stats = {
                "nonfinite": stats["nonfinite"] + bad.sum(),
                "area_min": jnp.minimum(stats["area_min"], areas.min()),
                "area_max": jnp.maximum(stats["area_max"], areas.max()),
                "speed_max": jnp.maximum(
                    stats["speed_max"], jnp.sqrt((vel**2).sum(-1)).max()
                ),
            }
            return (pos, vel, stats), None

        stats = {
            "nonfinite": jnp.int32(0),
            "area_min": jnp.inf,
            "area_max": -jnp.inf,
            "speed_max": jnp.float32(0),
        }
        (pos, vel, stats), _ = jax.lax.scan(
            control_step, (pos, vel, stats), jax.random.split(key, chunk)
        )
        return pos, vel, stats

    n_chunks = -(-total_steps // (batch * chunk))
    pos, vel = pos0, jnp.zeros_like(pos0)
    key = jax.random.key(seed)
    totals = {"nonfinite": 0, "area_min": np.inf, "area_max": -np.inf, "speed_max": 0.0}
    t0 = time.perf_counter()
    for chunk_index in range(n_chunks):
        key, key_chunk = jax.random.split(key)
        pos, vel, stats = run_chunk(pos, vel, key_chunk)
        stats = jax.device_get(stats)
        totals["nonfinite"] += int(stats["nonfinite"])
        totals["area_min"] = min(totals["area_min"], float(stats["area_min"]))
        totals["area_max"] = max(totals["area_max"], float(stats["area_max"]))
        totals["speed_max"] = max(totals["speed_max"], float(stats["speed_max"]))
        done = (chunk_index + 1) * batch * chunk
        print(f"  {done:>9d} steps, {totals['nonfinite']} non-finite", flush=True)
    wall = time.perf_counter() - t0
    totals.update(
        control_steps=n_chunks * batch * chunk,
        batch=batch,
        steps_per_arm=n_chunks * chunk,
        wall_s=wall,
    )
    return totals


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batches", type=int, nargs="+", default=[1, 64, 4096])
    parser.add_argument("--steps", type=int, default=50, help="control steps per call")
    parser.add_argument(
        "--dtypes",
        nargs="+",
        default=["float32", "float64"],
        choices=["float32", "float64"],
    )
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--unroll", type=int, default=None, help="RK4 substep unroll")
    parser.add_argument("--long", action="store_true", help="10⁶-step stability run")
    parser.add_argument("--long-steps", type=int, default=1_000_000)
    parser.add_argument("--long-batch", type=int, default=1000)
    parser.add_argument("--long-chunk", type=int, default=100)
    parser.add_argument("--json", type=str, default=None, help="write results here")
    args = parser.parse_args()

    device = jax.devices()[0]
    print(
        f"backend {jax.default_backend()}, device {device.device_kind}, "
        f"jax {jax.__version__}, {platform.node()}"
    )
    results = {"device": device.device_kind, "backend": jax.default_backend()}

    if args.long:
        totals = long_run(args.long_steps, args.long_batch, args.long_chunk)
        print(json.dumps(totals, indent=1))
        results["long"] = totals
        if totals["nonfinite"]:
            raise SystemExit(f"{totals['nonfinite']} non-finite arm states")
    else:
        unroll = args.unroll or (1 if jax.default_backend() == "cpu" else 5)
        rows = []
        print(
            f"{'dtype':8} {'batch':>6} {'steps':>6} {'compile s':>10} "
            f"{'call s':>8} {'steps/s':>12} {'x batch 1':>10}"
        )
        for dtype in args.dtypes:
            base = None
            for batch in args.batches:
                row = bench_throughput(batch, args.steps, dtype, args.repeats, unroll)
                rows.append(row)
                if batch == 1:
                    base = row["steps_per_s"]
                ratio = f"{row['steps_per_s'] / base:10.1f}" if base else f"{'-':>10}"
                print(
                    f"{dtype:8} {batch:6d} {args.steps:6d} {row['compile_s']:10.1f} "
                    f"{row['best_s']:8.3f} {row['steps_per_s']:12.0f} {ratio}",
                    flush=True,
                )
        results["throughput"] = rows
    if args.json:
        with open(args.json, "w") as f:
            json.dump(results, f, indent=1)


if __name__ == "__main__":
    main()
