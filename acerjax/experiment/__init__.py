"""Experiment infrastructure: chunked runs with checkpoint/resume, progress, CSV.

Generic over pytrees: the learner's vmapped carry (parameters, optimizer and
fixed-point states, replay databases, environment states, typed PRNG keys,
counters, metrics) is saved after every jitted chunk and restored bit for bit.
Checkpoints are orbax's (``CheckpointManager``: atomic commits, keep-N,
multi-host); this package adds the configuration fingerprint and per-row
checksums that refuse a checkpoint which must not be resumed. With several
processes (``jax.distributed``) each saves and checks its own shards and logs
its own learners (``docs/scaling.md``).
"""

from acerjax.experiment.checkpoint import (
    CheckpointError,
    CheckpointStore,
    check_config,
    read_manifest,
    restore_checkpoint,
    save_checkpoint,
)
from acerjax.experiment.csvlog import CsvLogger, merge_logs
from acerjax.experiment.fingerprint import (
    config_differences,
    config_fingerprint,
    describe_config,
)
from acerjax.experiment.progress import ChunkProgress
from acerjax.experiment.runner import (
    EXIT_STOPPED,
    RunResult,
    StopOnSignal,
    run_chunks,
)
from acerjax.experiment.sharding import (
    gather,
    learner_mesh,
    local_rows,
    maybe_initialize_distributed,
    pad_learners,
    shard_learners,
    sync_processes,
    unpad,
)

__all__ = [
    "CheckpointError",
    "CheckpointStore",
    "ChunkProgress",
    "CsvLogger",
    "EXIT_STOPPED",
    "RunResult",
    "StopOnSignal",
    "check_config",
    "config_differences",
    "config_fingerprint",
    "describe_config",
    "gather",
    "learner_mesh",
    "local_rows",
    "maybe_initialize_distributed",
    "merge_logs",
    "pad_learners",
    "read_manifest",
    "restore_checkpoint",
    "run_chunks",
    "save_checkpoint",
    "shard_learners",
    "sync_processes",
    "unpad",
]
