"""Where a sweep's time goes: environment vs replay updates.

Times, on the current backend, one jitted chunk of the paper's octopus learner
batch three ways, side by side in one run:

* ``full``: the learner as the sweep runs it (``comp_steps`` replay steps per
  environment step);
* ``env``: the same program with ``comp_steps = 0`` — acting, the batched
  arm, auto-reset, the database and episode bookkeeping, no replay.

``replay = full − env``. Prints ms per environment step for each part.

    python experiments/bench_sweep_breakdown.py                 # paper sizes
    python experiments/bench_sweep_breakdown.py --seeds 2 --constants 1e-2 1e-3 \
        --comp-steps 20 --chunk-steps 1000 --repeats 1   # the README's small job
"""

from __future__ import annotations

import argparse
import datetime
import json
import pathlib
import time

import jax

from acerjax.acer import hparam_grid, make_learner, octopus_preset


def _time_chunk(config, hparams, keys, chunk_steps, repeats):
    """Seconds per call of one jitted chunk (compile excluded, best of repeats)."""
    learner = make_learner(config)
    state = learner.jit_batched_init()(keys, hparams)
    run = learner.jit_batched_run(chunk_steps)
    state, _ = run(state, hparams)  # compile + first chunk
    jax.block_until_ready(state)
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        state, metrics = run(state, hparams)
        jax.block_until_ready((state, metrics))
        best = min(best, time.perf_counter() - start)
    return best, state, metrics


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, default=10)
    p.add_argument("--constants", nargs="*", default=["1e-2", "1e-3", "1e-4"])
    p.add_argument("--comp-steps", type=int, default=100)
    p.add_argument("--chunk-steps", type=int, default=1000)
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)

    config = octopus_preset(comp_steps=args.comp_steps)
    hparams, names = hparam_grid(
        config.hparams, [float(c) for c in args.constants], num_seeds=args.seeds
    )
    keys = jax.random.split(jax.random.key(0), len(names))
    full, _, _ = _time_chunk(config, hparams, keys, args.chunk_steps, args.repeats)
    env, _, _ = _time_chunk(
        config.replace(comp_steps=0), hparams, keys, args.chunk_steps, args.repeats
    )
    per_step = 1e3 / args.chunk_steps
    result = {
        "date": datetime.date.today().isoformat(),
        "device": str(jax.devices()[0].device_kind),
        "backend": jax.default_backend(),
        "learners": len(names),
        "comp_steps": args.comp_steps,
        "chunk_steps": args.chunk_steps,
        "ms_per_env_step": {
            "full": full * per_step,
            "env": env * per_step,
            "replay": (full - env) * per_step,
        },
    }
    ms = result["ms_per_env_step"]
    print(
        f"{result['device']} ({result['backend']}), {len(names)} learners, "
        f"comp_steps {args.comp_steps}, chunk {args.chunk_steps} steps"
    )
    print("ms per environment step (all learners together):")
    for part in ("full", "env", "replay"):
        print(f"  {part:7s} {ms[part]:9.3f}   ({ms[part] / ms['full']:6.1%} of full)")
    if args.json:
        pathlib.Path(args.json).write_text(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
