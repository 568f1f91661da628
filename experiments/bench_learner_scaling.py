"""Benchmark: ms per environment step as the learner axis grows (1 → 500).

The octopus preset's learner (N_A = 50, N_C = 100, N = 10⁴, comp_steps =
100, the fixed point) vmapped over 1, 50, 250 and 500 learners, with the
XLA replay and the fused replay (``replay_impl="pallas"``). Each row times
the sweep's own program, a jitted chunk of ``--chunk-steps`` environment
steps (acting, the arm, the database, episode bookkeeping and the replay),
compile excluded, best of ``--repeats`` calls after one warm-up call. The
replay runs at full intensity from the first step
(``LinearRamp(min_capacity=1)``), so a chunk costs what a chunk of the
sweep's steady state costs without first filling the database.

Rows go by learner count, both replays at each, and are written to
``--json`` as they are measured; a ``--deadline`` (seconds) starts nothing
new once passed (each row records its compile-and-first-call time).

Usage (one device call, ≤ 10 minutes)::

    python experiments/bench_learner_scaling.py --json $OUT/learner_scaling.json \\
        --deadline 500
    python experiments/bench_learner_scaling.py --learners 2 --impls xla \\
        --chunk-steps 3 --comp-steps 2 --repeats 1   # CPU smoke run
"""

from __future__ import annotations

import argparse
import datetime
import itertools
import json
import pathlib
import subprocess
import time

import jax

from acerjax.acer import LinearRamp, hparam_grid, make_learner, octopus_preset


def time_chunk(config, learners: int, chunk_steps: int, repeats: int) -> dict:
    """Seconds of one jitted chunk for ``learners`` learners (compile apart)."""
    hparams, _ = hparam_grid(config.hparams, [], num_seeds=learners)
    keys = jax.random.split(jax.random.key(0), learners)
    learner = make_learner(config)
    run = learner.jit_batched_run(chunk_steps)
    start = time.perf_counter()
    state = learner.jit_batched_init()(keys, hparams)
    state, metrics = run(state, hparams)  # compile + warm-up
    jax.block_until_ready((state, metrics))
    compile_s = time.perf_counter() - start
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        state, metrics = run(state, hparams)
        jax.block_until_ready((state, metrics))
        best = min(best, time.perf_counter() - start)
    faults = int(jax.device_get(metrics["fault/flag"]).sum())
    return {"seconds": best, "compile_and_first_s": compile_s, "faulted": faults}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--learners", type=int, nargs="+", default=[1, 50, 250, 500])
    p.add_argument(
        "--impls", nargs="+", choices=("xla", "pallas"), default=["xla", "pallas"]
    )
    p.add_argument(
        "--physics",
        choices=("xla", "pallas"),
        default="xla",
        help="the octopus arm's physics (OctopusArm(physics=...))",
    )
    p.add_argument("--comp-steps", type=int, default=100)
    p.add_argument("--chunk-steps", type=int, default=200)
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument("--deadline", type=float, default=None, help="seconds")
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)
    start = time.perf_counter()

    from acerjax.envs.octopus import OctopusArm

    commit = subprocess.run(
        ["git", "rev-parse", "HEAD"], capture_output=True, text=True, check=False
    ).stdout.strip()
    result = {
        "date": datetime.date.today().isoformat(),
        "commit": commit or None,
        "device": jax.devices()[0].device_kind,
        "backend": jax.default_backend(),
        "preset": "octopus",
        "physics": args.physics,
        "comp_steps": args.comp_steps,
        "chunk_steps": args.chunk_steps,
        "repeats": args.repeats,
        "rows": [],
    }
    print(
        f"{result['device']} ({result['backend']}), comp_steps {args.comp_steps},"
        f" chunks of {args.chunk_steps} env steps"
    )
    print(
        f"{'learners':>8} {'replay':>7} {'ms/env step':>12} {'µs/learner-step':>16}"
        f" {'compile s':>10}"
    )
    for n, impl in itertools.product(args.learners, args.impls):
        if args.deadline is not None and time.perf_counter() - start > args.deadline:
            result["stopped_at_deadline"] = True
            break
        config = octopus_preset(
            env=OctopusArm(physics=args.physics),
            comp_steps=args.comp_steps,
            intensity=LinearRamp(min_capacity=1),
            replay_impl=impl,
        )
        t = time_chunk(config, n, args.chunk_steps, args.repeats)
        ms = 1e3 * t["seconds"] / args.chunk_steps
        row = {
            "learners": n,
            "replay_impl": impl,
            "ms_per_env_step": ms,
            "us_per_learner_step": 1e3 * ms / n,
            "compile_and_first_s": t["compile_and_first_s"],
            "faulted_learners": t["faulted"],
        }
        result["rows"].append(row)
        print(
            f"{n:8d} {impl:>7} {ms:12.3f} {row['us_per_learner_step']:16.2f}"
            f" {t['compile_and_first_s']:10.1f}",
            flush=True,
        )
        if args.json:
            pathlib.Path(args.json).write_text(json.dumps(result, indent=1))
    result["wall_s"] = time.perf_counter() - start
    if args.json:
        pathlib.Path(args.json).write_text(json.dumps(result, indent=1))
    return result


if __name__ == "__main__":
    main()
