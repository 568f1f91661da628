"""Steps per second of the octopus arm in Gymnasium: one env vs the jitted batch.

    python experiments/bench_gym.py --steps 400 --num-envs 1 16 128 \
        --out docs/results/gym_cpu/bench_gym.json

The single-environment wrapper (``gymnasium.make``, NumPy in and out, one
jitted call per step) against ``gymnasium.make_vec(...,
vectorization_mode="vector_entry_point")`` (one jitted call per batch step).
Random discrete actions; the clock starts after one warm-up episode step
(compilation excluded) and stops once the last step's outputs are on the host.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import platform
import time

import gymnasium
import jax
import numpy as np

import acerjax.gym  # noqa: F401  (registers the ids)
from acerjax.gym import OCTOPUS_ID


def bench_single(steps: int, seed: int = 0) -> float:
    env = gymnasium.make(OCTOPUS_ID)
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    env.step(0)  # compiles
    start = time.perf_counter()
    for _ in range(steps):
        _, _, terminated, truncated, _ = env.step(int(rng.integers(6)))
        if terminated or truncated:
            env.reset()
    return steps / (time.perf_counter() - start)


def bench_vector(num_envs: int, steps: int, seed: int = 0) -> float:
    envs = gymnasium.make_vec(
        OCTOPUS_ID, num_envs=num_envs, vectorization_mode="vector_entry_point"
    )
    rng = np.random.default_rng(seed)
    envs.reset(seed=seed)
    envs.step(np.zeros(num_envs, np.int64))  # compiles
    start = time.perf_counter()
    for _ in range(steps):
        envs.step(rng.integers(0, 6, num_envs))  # outputs come back as NumPy
    return num_envs * steps / (time.perf_counter() - start)


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=400, help="timed steps per run")
    p.add_argument("--num-envs", type=int, nargs="+", default=[16, 128])
    p.add_argument("--device-label", default=None, help="e.g. '2-core CPU'")
    p.add_argument("--out", type=pathlib.Path, default=None)
    args = p.parse_args(argv)
    load_start = os.getloadavg()[0]
    rows = [
        {"wrapper": "single", "num_envs": 1, "steps_per_s": bench_single(args.steps)}
    ]
    for n in args.num_envs:
        rows.append(
            {
                "wrapper": "vector",
                "num_envs": n,
                "steps_per_s": bench_vector(n, args.steps),
            }
        )
    result = {
        "env": OCTOPUS_ID,
        "timed_steps_per_run": args.steps,
        "device": args.device_label or str(jax.devices()[0]),
        "jax": jax.__version__,
        "python": platform.python_version(),
        "date": time.strftime("%Y-%m-%d", time.gmtime()),
        # How busy the shared machine was (1-min load average, start and end).
        "load_average_1min": [round(load_start, 2), round(os.getloadavg()[0], 2)],
        "rows": [r | {"steps_per_s": round(r["steps_per_s"], 1)} for r in rows],
    }
    for r in result["rows"]:
        label = f"{r['wrapper']:>6} num_envs={r['num_envs']:>4}"
        print(f"{label}: {r['steps_per_s']:>10.1f} steps/s")
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(result, indent=1) + "\n")
    return result


if __name__ == "__main__":
    main()
