"""One of two processes, the second of which reaches the collectives late.

    JAX_COORDINATOR_ADDRESS=localhost:PORT JAX_NUM_PROCESSES=2 JAX_PROCESS_ID=K \
        python late_peer_run.py --late SECONDS

Process 1 sleeps ``--late`` seconds before each of two cross-process
collectives of ``acerjax.experiment.sharding`` (a ``gather``, then a
``sync_processes``), longer than the 30 s Gloo gives a late peer. Both must
get through and print one JSON line with the gathered rows.
"""

from __future__ import annotations

import argparse
import json
import os
import time


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--late", type=float, required=True)
    args = p.parse_args()
    os.environ["XLA_FLAGS"] = (
        os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=1"
    )
    import jax

    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    from acerjax.experiment.sharding import maybe_initialize_distributed

    assert maybe_initialize_distributed(), "JAX_COORDINATOR_ADDRESS is not set"
    import numpy as np

    from acerjax.experiment.sharding import (
        gather,
        learner_mesh,
        shard_learners,
        sync_processes,
    )

    k = jax.process_index()
    rows = shard_learners(np.arange(4, dtype=np.int32), learner_mesh())
    if k == 1:
        time.sleep(args.late)
    gathered = gather(rows).tolist()
    if k == 1:
        time.sleep(args.late)
    sync_processes("late_peer_done")
    print(json.dumps({"process": k, "gathered": gathered}), flush=True)


if __name__ == "__main__":
    main()
