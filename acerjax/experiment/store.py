"""A directory of numbered chunk checkpoints: orbax's ``CheckpointManager``.

Layout: ``<directory>/chunk_000007/`` is the committed checkpoint taken after
chunk 7 (0-based), in the format of :mod:`acerjax.experiment.checkpoint`.
orbax commits each save atomically (a temporary
``chunk_000008.orbax-checkpoint-tmp-*`` directory, renamed when complete),
never lists an unfinished one as a step, removes those left by a killed save
when the store is opened, keeps the newest ``keep`` checkpoints, and with
several processes (``jax.distributed``; every process makes the same calls)
does the barriers and lets each process write its own shards.
"""

from __future__ import annotations

import os
import pathlib
from typing import Any, TypeVar

import orbax.checkpoint as ocp

from acerjax.experiment import checkpoint

PyTree = TypeVar("PyTree")

STEP_PREFIX = "chunk"


class CheckpointStore:
    """Saves, lists and restores per-chunk checkpoints in a directory.

    Example:
      >>> import tempfile, jax.numpy as jnp
      >>> store = CheckpointStore(tempfile.mkdtemp(), keep=2)
      >>> for c in range(4):
      ...     _ = store.save(c, {"x": jnp.full(2, c)}, config="toy")
      >>> store.chunks(), store.latest()
      ([2, 3], 3)
      >>> store.restore(3, {"x": jnp.zeros(2, int)}, config="toy")["x"].tolist()
      [3, 3]
      >>> store.close()
    """

    def __init__(self, directory: str | os.PathLike, *, keep: int = 2):
        """Opens (and creates) a checkpoint directory.

        Leftovers of saves a kill cut short are removed here.

        Args:
          directory: where the checkpoints live.
          keep: how many of the newest checkpoints :meth:`save` keeps (>= 1).

        Raises:
          ValueError: ``keep`` < 1.
        """
        if not isinstance(keep, int) or isinstance(keep, bool) or keep < 1:
            raise ValueError(f"keep must be an int >= 1, got {keep!r}")
        self.directory = pathlib.Path(directory).resolve()
        self.keep = keep
        self._manager = ocp.CheckpointManager(
            self.directory,
            options=ocp.CheckpointManagerOptions(
                max_to_keep=keep,
                step_prefix=STEP_PREFIX,
                step_format_fixed_length=6,
                # The runner logs a chunk only after its save returns: the
                # commit must be done by then.
                enable_async_checkpointing=False,
                cleanup_tmp_directories=True,
                save_root_metadata=False,
                create=True,
            ),
            item_names=(checkpoint.STATE, checkpoint.MANIFEST),
        )

    def close(self) -> None:
        """Waits for orbax's background work and releases it."""
        self._manager.close()

    def __enter__(self) -> CheckpointStore:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def path(self, chunk: int) -> pathlib.Path:
        """The directory of the checkpoint taken after ``chunk`` (0-based)."""
        return self.directory / f"{STEP_PREFIX}_{chunk:06d}"

    def chunks(self) -> list[int]:
        """The chunks that have a committed checkpoint, ascending."""
        self._manager.reload()
        return sorted(self._manager.all_steps())

    def latest(self) -> int | None:
        """The newest committed chunk, or ``None`` when there is none."""
        chunks = self.chunks()
        return chunks[-1] if chunks else None

    def save(self, chunk: int, state: Any, *, config: Any) -> pathlib.Path:
        """Commits the checkpoint of ``chunk``; orbax drops all but the newest ``keep``.

        Args:
          chunk: 0-based index of the chunk just finished.
          state: the pytree to save.
          config: the run's configuration (see
            :func:`~acerjax.experiment.checkpoint.save_checkpoint`).

        Returns:
          The committed checkpoint directory.

        Raises:
          CheckpointError: the checkpoint of ``chunk`` exists already.
        """
        args = checkpoint.save_args(state, config=config, metadata={"chunk": chunk})
        try:
            saved = self._manager.save(chunk, args=args, force=True)
        except ocp.checkpoint_manager.StepAlreadyExistsError as e:
            raise checkpoint.CheckpointError(
                f"cannot save: checkpoint {self.path(chunk)} already exists"
            ) from e
        if not saved:
            raise checkpoint.CheckpointError(
                f"orbax did not save {self.path(chunk)} (an older chunk than "
                f"the newest, {self._manager.latest_step()}?)"
            )
        self._manager.wait_until_finished()
        return self.path(chunk)

    def check_config(self, chunk: int, config: Any) -> None:
        """Refuses the checkpoint of ``chunk`` if another configuration wrote it.

        Raises:
          CheckpointError: as :func:`~acerjax.experiment.checkpoint.check_config`.
        """
        checkpoint.check_config(self.path(chunk), config)

    def restore(
        self, chunk: int, like: PyTree, *, config: Any, sharding: Any = None
    ) -> PyTree:
        """Restores and verifies the checkpoint of ``chunk``.

        Args:
          chunk: a chunk listed by :meth:`chunks`.
          like: the template (see
            :func:`~acerjax.experiment.checkpoint.restore_checkpoint`).
          config: the current run's configuration.
          sharding: where the leaves go (see
            :func:`~acerjax.experiment.checkpoint.restore_checkpoint`).

        Returns:
          The saved pytree, bit for bit.

        Raises:
          CheckpointError: as :func:`restore_checkpoint`, or the manifest names
            another chunk than the directory (a renamed checkpoint).
        """
        path = self.path(chunk)
        recorded = checkpoint.read_manifest(path)["metadata"].get("chunk")
        if recorded != chunk:
            raise checkpoint.CheckpointError(
                f"corrupt checkpoint {path}: its manifest is for chunk {recorded}"
            )
        return checkpoint.restore_checkpoint(
            path, like, config=config, sharding=sharding
        )
