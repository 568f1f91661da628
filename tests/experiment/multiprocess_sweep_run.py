"""One of several processes of a toy sweep (run as a subprocess, one per process).

    JAX_COORDINATOR_ADDRESS=localhost:PORT JAX_NUM_PROCESSES=2 JAX_PROCESS_ID=K \
        python multiprocess_sweep_run.py --local-devices 2 --out DIR

Joins ``jax.distributed`` through ``maybe_initialize_distributed`` (CPU
collectives: gloo) with ``--local-devices`` simulated CPU devices per process,
then runs the toy sweep of ``sharded_sweep_run.py`` (6 learners, so 2 × 2
devices pad to 8) twice: one chunk, then to its end, so the rest starts from
the checkpoint the processes wrote together. Afterwards:

* ``DIR/final.p{K}.npz``: this process's learners (``learners``) and their
  final metrics;
* ``DIR/generic/``: a small checkpoint of a global array, global typed keys
  and host arrays, saved by every process together, restored by both into
  the learner sharding (each checks its own rows), and left for the
  single-process test to read back (``DIR/generic_expected.npz`` is what it
  must hold);
* ``DIR/corrupt/``: a copy of it with one byte of process 1's array data
  flipped, which both processes must refuse (``corrupt_refused``).

Prints a JSON line per process.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import shutil
import sys

_REPO = pathlib.Path(__file__).resolve().parents[2]


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--local-devices", type=int, required=True)
    p.add_argument("--out", required=True)
    args = p.parse_args()
    # Must precede the first JAX import: the CPU device count is read once.
    os.environ["XLA_FLAGS"] = (
        os.environ.get("XLA_FLAGS", "")
        + f" --xla_force_host_platform_device_count={args.local_devices}"
    )
    import jax

    # Cross-process collectives on CPU (JAX's default, spelled out).
    jax.config.update("jax_cpu_collectives_implementation", "gloo")

    from acerjax.experiment.sharding import maybe_initialize_distributed

    assert maybe_initialize_distributed(), "JAX_COORDINATOR_ADDRESS is not set"

    import numpy as np

    cache = os.environ.get("ACERJAX_JAX_CACHE", str(_REPO / ".jax_cache"))
    jax.config.update("jax_compilation_cache_dir", cache)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.2)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    sys.path.insert(0, str(_REPO / "tests" / "acer"))
    from acer_toy_setup import toy_sweep_spec

    from acerjax.experiment import (
        CheckpointError,
        CheckpointStore,
        read_manifest,
        restore_checkpoint,
        save_checkpoint,
    )
    from acerjax.experiment.sharding import (
        learner_mesh,
        learner_sharding,
        local_rows,
        shard_learners,
        sync_processes,
    )
    from acerjax.experiment.sweep import run_sweep

    k = jax.process_index()
    chunk = 200

    def spec(env_steps):
        # The sweep of sharded_sweep_run.py; the test compares the two.
        return toy_sweep_spec(env_steps, chunk)

    out = pathlib.Path(args.out)
    first = run_sweep(spec(chunk), out, progress=False)
    result = run_sweep(spec(4 * chunk), out, progress=False)
    np.savez(
        out / f"final.p{k}.npz", learners=np.asarray(result.learners), **result.metrics
    )

    # A generic checkpoint: every process saves it, the test reads it alone.
    mesh = learner_mesh()
    sharding = learner_sharding(mesh)
    tree = {
        # Random bits, 2 KiB a row: over orbax's 1 KiB inlining limit and
        # incompressible, so each process's rows are stored verbatim in its
        # own data files.
        "x": np.random.default_rng(0).integers(0, 2**32, (8, 512), np.uint32),
        "key": jax.random.split(jax.random.key(5), 8),
    }
    # Host leaves, the same on every process: saved whole (by process 0),
    # read whole by each process, then laid out where asked.
    host = {"step": np.int32(11), "table": np.arange(16, dtype=np.int32).reshape(8, 2)}
    generic = shard_learners(tree, mesh) | host
    save_checkpoint(out / "generic", generic, config={"toy": 1})
    if k == 0:
        np.savez(
            out / "generic_expected.npz",
            x=tree["x"],
            key=np.asarray(jax.random.key_data(tree["key"])),
        )
    # Restored by both processes into the learner sharding: each checks its
    # rows. Then a copy with one byte of row 5 flipped: only process 1 (rows
    # 4-7) checks that row, and both must refuse the copy.
    like = jax.eval_shape(lambda: generic)
    placement = {"x": sharding, "key": sharding, "step": None, "table": sharding}
    back = restore_checkpoint(
        out / "generic", like, config={"toy": 1}, sharding=placement
    )
    rows, mine = local_rows({k: back[k] for k in ("x", "key", "table")})
    assert rows.tolist() == list(range(4 * k, 4 * k + 4)), rows
    assert np.array_equal(mine["x"], tree["x"][rows])
    assert np.array_equal(mine["key"], jax.random.key_data(tree["key"])[rows])
    assert np.array_equal(mine["table"], host["table"][rows])
    assert back["x"].sharding == back["table"].sharding == sharding
    assert int(back["step"]) == 11
    if k == 0:
        shutil.copytree(out / "generic", out / "corrupt")
        row = tree["x"][5].tobytes()
        flipped = 0
        for f in (out / "corrupt" / "state").rglob("*"):
            raw = f.read_bytes() if f.is_file() else b""
            if row in raw:
                at = raw.index(row) + 1
                f.write_bytes(raw[:at] + bytes([raw[at] ^ 0xFF]) + raw[at + 1 :])
                flipped += 1
        assert flipped == 1, f"row 5 of x is stored raw in {flipped} files"
    sync_processes("corrupt_copy_written")
    refused = None
    try:
        restore_checkpoint(out / "corrupt", like, config={"toy": 1}, sharding=placement)
    except CheckpointError as e:
        refused = str(e)

    with CheckpointStore(out / "checkpoints" / "toy") as store:
        saved = read_manifest(store.path(store.latest()))
    print(
        json.dumps(
            {
                "process": k,
                "processes": jax.process_count(),
                "devices": jax.device_count(),
                "local_devices": jax.local_device_count(),
                "first_chunks_run": first.chunks_run,
                "resumed_from": result.resumed_from,
                "chunks_run": result.chunks_run,
                "learners": result.learners,
                "figures": len(result.figures),
                "checkpoint_processes": saved.get("processes"),
                "global_leaves": sum(e["global"] for e in saved["leaves"]),
                "leaves": len(saved["leaves"]),
                "corrupt_refused": refused,
            }
        )
    )


if __name__ == "__main__":
    main()
