"""A tiny resumable run for the kill/resume tests (run as a subprocess).

The carry has what a learner's has: typed PRNG keys, a ring buffer with a
validity mask and write position, bfloat16 parameters, NamedTuple counters, a
per-learner hyperparameter, all vmapped over learners. The ``--die-*`` flags
SIGKILL the process at a chosen instant of a chosen chunk, so a test can
interrupt the run deterministically and resume it by running the same command
without the flag. SIGTERM and SIGINT stop it gracefully (the sweeps'
:class:`StopOnSignal`): the chunk in flight is saved and logged, and the
process exits with ``EXIT_STOPPED``; ``--sigterm-in-chunk N`` sends itself a
SIGTERM while chunk N is in flight, ``--chunk-sleep-s`` makes every chunk last
that long (for a signal sent from outside).

    python toy_resumable_run.py --workdir DIR [--die-after-save N]
        [--die-during-save N] [--die-in-hook N] [--checkpoint-every-s S]
        [--sigterm-in-chunk N] [--chunk-sleep-s S]

Writes ``DIR/ckpt/`` (checkpoints), ``DIR/log.csv`` and, when the run
completes, ``DIR/final.npz`` (every leaf of the final carry and metrics, keys
as key data); prints a JSON summary line.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import signal
import sys
import time
from typing import NamedTuple

import jax

_REPO = pathlib.Path(__file__).resolve().parents[2]
jax.config.update(
    "jax_compilation_cache_dir",
    os.environ.get("ACERJAX_JAX_CACHE", str(_REPO / ".jax_cache")),
)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.2)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)

import flax.struct  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import orbax.checkpoint as ocp  # noqa: E402

from acerjax.experiment import checkpoint as ckpt_module  # noqa: E402
from acerjax.experiment import csvlog, runner  # noqa: E402

N_LEARNERS = 3
BUFFER = 5  # ring-buffer capacity; 4 steps per chunk make it wrap around
STEPS_PER_CHUNK = 4
TOTAL_CHUNKS = 6
CONFIG = {"toy": "resumable", "buffer": BUFFER, "steps_per_chunk": STEPS_PER_CHUNK}
COLUMNS = ["learner", "env_steps", "return", "param0", "full"]


class Counters(NamedTuple):
    env_steps: jax.Array  # shape=(), dtype=int32
    chunks: jax.Array  # shape=(), dtype=int32


@flax.struct.dataclass
class Ring:
    data: jax.Array  # [BUFFER, 2] float32
    valid: jax.Array  # [BUFFER] bool
    pos: jax.Array  # shape=(), dtype=int32


@flax.struct.dataclass
class Carry:
    key: jax.Array  # typed key
    params: jax.Array  # [3] bfloat16
    scale: jax.Array  # shape=(), float32: the per-learner hyperparameter
    ring: Ring
    counters: Counters
    ret: jax.Array  # shape=(), float32


def init_one(key: jax.Array, scale: jax.Array) -> Carry:
    key, key_params = jax.random.split(key)
    return Carry(
        key=key,
        params=jax.random.normal(key_params, (3,)).astype(jnp.bfloat16),
        scale=scale,
        ring=Ring(
            data=jnp.zeros((BUFFER, 2), jnp.float32),
            valid=jnp.zeros((BUFFER,), bool),
            pos=jnp.zeros((), jnp.int32),
        ),
        counters=Counters(jnp.zeros((), jnp.int32), jnp.zeros((), jnp.int32)),
        ret=jnp.zeros((), jnp.float32),
    )


def chunk_one(carry: Carry) -> tuple[Carry, dict[str, jax.Array]]:
    def env_step(c: Carry, _):
        key, key_obs = jax.random.split(c.key)
        obs = jax.random.normal(key_obs, (2,)) * c.scale
        ring = Ring(
            data=c.ring.data.at[c.ring.pos].set(obs),
            valid=c.ring.valid.at[c.ring.pos].set(True),
            pos=(c.ring.pos + 1) % BUFFER,
        )
        params = (c.params.astype(jnp.float32) * 0.9 + obs.mean()).astype(jnp.bfloat16)
        c = c.replace(
            key=key,
            params=params,
            ring=ring,
            counters=c.counters._replace(env_steps=c.counters.env_steps + 1),
            ret=c.ret + obs.sum(),
        )
        return c, {"train/return": c.ret, "train/full": ring.valid.all()}

    carry, metrics = jax.lax.scan(env_step, carry, None, length=STEPS_PER_CHUNK)
    carry = carry.replace(
        counters=carry.counters._replace(chunks=carry.counters.chunks + 1)
    )
    return carry, metrics


chunk_fn = jax.jit(jax.vmap(chunk_one))


def init_fn() -> Carry:
    keys = jax.random.split(jax.random.key(7), N_LEARNERS)
    scales = jnp.linspace(0.5, 1.5, N_LEARNERS, dtype=jnp.float32)
    return jax.vmap(init_one)(keys, scales)


def _die():
    sys.stdout.flush()
    os.kill(os.getpid(), signal.SIGKILL)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--workdir", type=pathlib.Path, required=True)
    parser.add_argument("--die-after-save", type=int, default=None)
    parser.add_argument("--die-during-save", type=int, default=None)
    parser.add_argument("--die-in-hook", type=int, default=None)
    parser.add_argument("--keep", type=int, default=2)
    parser.add_argument("--checkpoint-every-s", type=float, default=0.0)
    parser.add_argument("--sigterm-in-chunk", type=int, default=None)
    parser.add_argument("--chunk-sleep-s", type=float, default=0.0)
    args = parser.parse_args(argv)

    # Kill points in a save. The library is patched from here so that it
    # carries no test hooks: the attributes are looked up at call time.
    store_save = ckpt_module.CheckpointStore.save
    finalize = ocp.CompositeCheckpointHandler.finalize

    def save_then_maybe_die(self, chunk, state, *, config):
        out = store_save(self, chunk, state, config=config)
        if chunk == args.die_after_save:
            _die()  # committed, but not logged
        return out

    def maybe_die_then_finalize(self, directory):
        # orbax finalizes the items in the temporary directory, then renames it.
        if f"chunk_{args.die_during_save:06d}" in str(directory):
            _die()  # every item written, the commit not done
        return finalize(self, directory)

    ckpt_module.CheckpointStore.save = save_then_maybe_die
    if args.die_during_save is not None:
        ocp.CompositeCheckpointHandler.finalize = maybe_die_then_finalize

    log = csvlog.CsvLogger(args.workdir / "log.csv", COLUMNS)

    def on_chunk(chunk: int, carry: Carry, metrics) -> None:
        rows = [
            {
                "learner": i,
                "env_steps": carry.counters.env_steps[i],
                "return": metrics["train/return"][i, -1],
                "param0": carry.params[i, 0],
                "full": metrics["train/full"][i, -1],
            }
            for i in range(N_LEARNERS)
        ]
        if chunk == args.die_in_hook:
            # A kill in the middle of logging: one row written, a torn one.
            log.append(chunk, rows[:1])
            with open(log.path, "a") as f:
                f.write(f"{chunk},1,")
            _die()
        log.append(chunk, rows)

    def timed_chunk_fn(carry):
        out = chunk_fn(carry)  # dispatched: the chunk is in flight
        if isinstance(carry.counters.chunks, jax.core.Tracer):
            return out  # run_chunks traces it for the shapes on a resume
        if int(carry.counters.chunks[0]) == args.sigterm_in_chunk:
            os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(args.chunk_sleep_s)
        return out

    with runner.StopOnSignal() as stop:
        result = runner.run_chunks(
            timed_chunk_fn,
            init_fn,
            total_chunks=TOTAL_CHUNKS,
            ckpt_dir=args.workdir / "ckpt",
            config=CONFIG,
            keep=args.keep,
            on_chunk=on_chunk,
            on_rewind=log.rewind,
            checkpoint_every_s=args.checkpoint_every_s,
            stop_requested=stop,
        )
    summary = {"resumed_from": result.resumed_from, "chunks_run": result.chunks_run}
    if result.stopped_by_request:
        print(json.dumps(dict(summary, saved=list(result.saved))), flush=True)
        sys.exit(runner.EXIT_STOPPED)
    flat = jax.tree_util.tree_flatten_with_path((result.carry, result.metrics))[0]
    arrays = {}
    for path, leaf in flat:
        if jax.dtypes.issubdtype(leaf.dtype, jax.dtypes.prng_key):
            leaf = jax.random.key_data(leaf)
        # npz cannot hold bfloat16: store raw bytes plus the dtype name.
        arr = np.asarray(leaf)
        name = jax.tree_util.keystr(path)
        arrays[name] = arr.reshape(-1).view(np.uint8)
        arrays[name + ":type"] = np.array(f"{arr.dtype}{list(arr.shape)}")
    np.savez(args.workdir / "final.npz", **arrays)
    print(json.dumps(summary), flush=True)


if __name__ == "__main__":
    main()
