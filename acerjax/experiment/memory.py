"""What a sweep's state needs in memory, against what the device has, before compiling.

The carry of a sweep is every learner's state: networks, fixed-point states,
the environment and, by far the largest, the replay database (``buffer_size``
rows a learner). Its size follows from shapes alone (``jax.eval_shape``: no
compilation, no allocation), so a sweep too large for its device is refused
in a second with both numbers, instead of after minutes of compiling and an
out-of-memory crash. The estimate is a lower bound: XLA's temporaries and
the checkpoint's host copy come on top, so a sweep near the limit can still
fail.
"""

from __future__ import annotations

import dataclasses
import os
from typing import Any

import jax
import numpy as np


class SweepTooLarge(ValueError):
    """The sweep's state alone does not fit the device's memory."""


def _tree_bytes(tree: Any) -> int:
    return sum(
        int(np.prod(x.shape)) * x.dtype.itemsize  # PRNG key dtypes too
        for x in jax.tree.leaves(tree)
        if hasattr(x, "shape")
    )


def learner_bytes(learner: Any, hparams: Any, key: jax.Array) -> tuple[int, int]:
    """Bytes of one learner's state and of its replay database, from shapes.

    Args:
      learner: an ``acerjax.acer.Learner`` (``init(key, hparams)``).
      hparams: the batched hparams ``[B, ...]`` (their row shape is used).
      key: the batched keys ``[B]``.

    Returns:
      ``(state bytes, database bytes)`` of one learner.
    """
    row = jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape[1:], x.dtype), hparams)
    one_key = jax.ShapeDtypeStruct(key.shape[1:], key.dtype)
    state = jax.eval_shape(learner.init, one_key, row)
    return _tree_bytes(state), _tree_bytes(state.buffer)


def device_memory(device: jax.Device) -> tuple[int | None, str]:
    """``(bytes, what they are)``: the device's memory, else the host's RAM.

    Accelerators report ``bytes_limit`` in ``memory_stats()``; a CPU device
    reports nothing and uses the host's RAM (``os.sysconf``).
    """
    try:
        stats = device.memory_stats() or {}
    except Exception:  # noqa: BLE001 (backends without the call raise their own)
        stats = {}
    if "bytes_limit" in stats:
        return int(stats["bytes_limit"]), f"memory of {device}"
    try:
        return os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"), "host RAM"
    except (ValueError, OSError, AttributeError):  # no sysconf (Windows)
        return None, "unknown memory"


@dataclasses.dataclass(frozen=True)
class MemoryEstimate:
    """A sweep's state against the memory of one device (or of the host).

    Attributes:
      learners: learners held in that memory (one device's share, or every
        CPU device's of this process: they share the host's RAM).
      state_bytes, database_bytes: per learner.
      available: bytes of that memory (``None``: unknown).
      where: what ``available`` is, e.g. ``"host RAM"``.
    """

    learners: int
    state_bytes: int
    database_bytes: int
    available: int | None
    where: str

    @property
    def needed(self) -> int:
        return self.learners * self.state_bytes

    @property
    def fits(self) -> bool:
        return self.available is None or self.needed <= self.available


def estimate(learner: Any, hparams: Any, keys: jax.Array, mesh) -> MemoryEstimate:
    """The estimate for the ``[P]`` learners ``hparams``/``keys`` over ``mesh``."""
    state, database = learner_bytes(learner, hparams, keys)
    device = mesh.devices.flat[0]
    padded = int(keys.shape[0])
    if device.platform == "cpu":
        # Every CPU device of a process lives in the same RAM.
        local = sum(d.process_index == jax.process_index() for d in mesh.devices.flat)
        learners = padded * local // mesh.size
    else:
        learners = padded // mesh.size
    available, where = device_memory(device)
    return MemoryEstimate(learners, state, database, available, where)


def size(n: float) -> str:
    """Bytes for a reader: ``"12.3 MB"``, ``"4.50 GB"``."""
    for unit, scale in (("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if n >= scale:
            return f"{n / scale:.3g} {unit}"
    return f"{int(n)} B"


def check_fits(e: MemoryEstimate) -> None:
    """Raises :class:`SweepTooLarge` (one line, both numbers, the flag) if needed.

    Raises:
      SweepTooLarge: the learners' state exceeds the memory.
    """
    if e.fits:
        return
    raise SweepTooLarge(
        f"the sweep's state needs {size(e.needed)} for {e.learners} learners "
        f"({size(e.state_bytes)} each, {size(e.database_bytes)} of it the replay "
        f"database), more than the {size(e.available)} of {e.where}: lower "
        "--seeds (or the database size, AcerConfig.buffer_size)"
    )
