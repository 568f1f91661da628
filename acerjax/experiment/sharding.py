"""Spread the learner axis of a sweep over every device with JAX's own sharding.

A sweep's carry, hparams and metrics all have the learner axis ``[B]``
outermost. Sharded over a 1-D mesh named ``"learners"``, the same jitted
``vmap`` runs ``B / D`` learners on each of ``D`` devices without any
communication (learners are independent). :func:`pad_learners` repeats the
last learner up to a multiple of ``D`` and :func:`unpad` drops the copies.
With several processes (:func:`maybe_initialize_distributed`) the mesh spans
every process, :func:`shard_learners` builds global arrays, :func:`local_rows`
reads a process's own rows, :func:`gather` brings small arrays to every host
and :func:`sync_processes` is a barrier (``docs/scaling.md``).
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from typing import Any, TypeVar

import jax
import numpy as np
from jax._src import distributed as jax_distributed  # the coordination client
from jax.experimental import multihost_utils
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from acerjax.acer.config import check_int

LEARNER_AXIS = "learners"

PyTree = TypeVar("PyTree")


def learner_mesh(devices: Sequence[jax.Device] | None = None) -> Mesh:
    """A 1-D mesh with axis ``"learners"`` over ``devices`` (default: all).

    Example:
      >>> mesh = learner_mesh()
      >>> mesh.axis_names, mesh.size == jax.device_count()
      (('learners',), True)
    """
    devices = jax.devices() if devices is None else list(devices)
    if not devices:
        raise ValueError("learner_mesh needs at least one device")
    return Mesh(np.asarray(devices, dtype=object), (LEARNER_AXIS,))


def learner_sharding(mesh: Mesh) -> NamedSharding:
    """``NamedSharding(mesh, P("learners"))``: learners split, the rest not.

    Example:
      >>> learner_sharding(learner_mesh()).spec == PartitionSpec("learners")
      True
    """
    return NamedSharding(mesh, PartitionSpec(LEARNER_AXIS))


def _num_learners(tree: Any) -> int:
    """The common leading (learner) dimension of every leaf of ``tree``."""
    sizes = {np.shape(x)[0] if np.ndim(x) else None for x in jax.tree.leaves(tree)}
    if not sizes or None in sizes or len(sizes) != 1:
        raise ValueError(f"leaves need one common leading axis, found {sizes}")
    return sizes.pop()


def pad_learners(tree: PyTree, multiple: int) -> tuple[PyTree, int]:
    """Pads the learner axis to a multiple of ``multiple`` with the last learner.

    A copy of learner ``B - 1`` (keys included) computes what a real one
    does: valid numbers, no NaN, no fault.

    Returns:
      ``(padded, B)``: the tree with ``ceil(B / multiple) * multiple``
      learners, and the real count ``B`` to pass to :func:`unpad`.

    Example:
      >>> padded, real = pad_learners({"x": np.arange(5)}, 4)
      >>> padded["x"].tolist(), real
      ([0, 1, 2, 3, 4, 4, 4, 4], 5)
    """
    check_int("multiple", multiple)
    real = _num_learners(tree)
    pad = -real % multiple
    if pad == 0:
        return tree, real
    index = np.concatenate([np.arange(real), np.full(pad, real - 1)])
    return jax.tree.map(lambda x: x[index], tree), real


def unpad(tree: PyTree, num_real: int) -> PyTree:
    """Keeps the first ``num_real`` learners (:func:`pad_learners`' count).

    Example:
      >>> unpad({"x": np.arange(8)}, 5)["x"].tolist()
      [0, 1, 2, 3, 4]
    """
    return jax.tree.map(lambda x: x[:num_real], tree)


def shard_learners(tree: PyTree, mesh: Mesh) -> PyTree:
    """Places every leaf with its leading axis split over the mesh's devices.

    Every leading dimension must be a multiple of ``mesh.size`` (see
    :func:`pad_learners`). Arrays already laid out so are not copied, so it is
    cheap on every carry, e.g. after a checkpoint restore.

    Example:
      >>> x = shard_learners(np.arange(4.0), learner_mesh())
      >>> x.sharding.spec == PartitionSpec("learners")
      True
    """
    sharding = learner_sharding(mesh)
    size = _num_learners(tree)
    if size % mesh.size:
        raise ValueError(
            f"{size} learners do not split over {mesh.size} devices; pad first"
        )
    if jax.process_count() == 1:
        return jax.device_put(tree, sharding)
    # Several processes: each holds the whole (identically built) tree on the
    # host and hands JAX the rows its own devices own
    # (tests/experiment/test_multiprocess.py).
    return jax.tree.map(lambda x: _global_array(x, sharding), tree)


def _global_array(x: Any, sharding: NamedSharding) -> jax.Array:
    """A global array from a host-complete or a global one (several processes)."""
    if isinstance(x, jax.Array) and x.sharding == sharding:
        return x
    if isinstance(x, jax.Array) and not x.is_fully_addressable:
        # Already global, laid out otherwise: no host holds all of it.
        return jax.jit(lambda a: a, out_shardings=sharding)(x)
    impl = jax.random.key_impl(x) if is_key(x) else None
    data = np.asarray(x if impl is None else jax.random.key_data(x))
    out = jax.make_array_from_callback(data.shape, sharding, lambda i: data[i])
    return out if impl is None else jax.random.wrap_key_data(out, impl=impl)


def local_rows(tree: Any) -> tuple[np.ndarray, Any]:
    """The learner rows this process holds, as host arrays.

    Every leaf must be split along its leading axis only, the same way (as
    :func:`shard_learners` lays it out); rows on several devices are read once.

    Returns:
      ``(rows, local)``: the sorted global indices of this process's rows, and
      the tree restricted to them (NumPy; typed keys as their key data).

    Example:
      >>> rows, local = local_rows(shard_learners(np.arange(4.0), learner_mesh()))
      >>> rows.tolist(), local.tolist()
      ([0, 1, 2, 3], [0.0, 1.0, 2.0, 3.0])
    """
    found = None

    def rows_of(x):
        nonlocal found
        if is_key(x):
            x = jax.random.key_data(x)
        if not x.ndim:
            raise ValueError("local_rows needs leaves with a leading learner axis")
        blocks = {}
        for shard in x.addressable_shards:
            (start, stop, _), *rest = (
                i.indices(n) for i, n in zip(shard.index, x.shape, strict=True)
            )
            if any(r != (0, n, 1) for r, n in zip(rest, x.shape[1:], strict=True)):
                raise ValueError(f"a leaf {x.shape} is split along a trailing axis")
            blocks.setdefault(start, (stop, shard))
        starts = sorted(blocks)
        rows = np.concatenate(
            [np.arange(s, blocks[s][0]) for s in starts] or [np.zeros(0, int)]
        )
        if found is None:
            found = rows
        elif not np.array_equal(found, rows):
            raise ValueError("the leaves are not split over the same rows")
        return np.concatenate([np.asarray(blocks[s][1].data) for s in starts])

    local = jax.tree.map(rows_of, tree)
    if found is None:
        raise ValueError("local_rows needs a tree with at least one leaf")
    return found, local


# Seconds a process waits at ``align_processes`` for the slowest one.
ALIGN_TIMEOUT_S = 1800
_barriers = iter(range(1 << 62))  # same sequence on every process (SPMD)


def align_processes() -> None:
    """Waits, on the coordination service, until every process is here.

    Called before each cross-process collective: Gloo (CPU) gives a late peer
    only 30 s, and processes that compile or checkpoint on a loaded machine
    drift further apart. It uses ``jax._src.distributed.global_state.client``
    (not public, but what orbax's multi-host barriers call).
    """
    if jax.process_count() == 1:
        return
    client = jax_distributed.global_state.client
    if client is not None:
        client.wait_at_barrier(
            f"acerjax/align/{next(_barriers)}", ALIGN_TIMEOUT_S * 1000
        )


def gather(tree: PyTree) -> PyTree:
    """Every host gets the whole of each (global) array, as NumPy.

    For small per-learner arrays (episode counts, flags): every byte goes to
    every host. With one process it is ``jax.device_get``.

    Example:
      >>> gather({"n": shard_learners(np.arange(4), learner_mesh())})["n"].tolist()
      [0, 1, 2, 3]
    """
    if jax.process_count() == 1:
        return jax.device_get(tree)
    align_processes()
    return multihost_utils.process_allgather(tree, tiled=True)


def sync_processes(name: str) -> None:
    """A barrier: returns once every process called it with ``name``.

    ``multihost_utils.sync_global_devices`` (which also checks that all
    reached the *same* barrier); a no-op with one process.

    Example:
      >>> sync_processes("after_setup")  # one process: returns at once
    """
    if jax.process_count() > 1:
        align_processes()
        multihost_utils.sync_global_devices(name)


def is_primary() -> bool:
    """Whether this process writes the shared files (process 0).

    Example:
      >>> is_primary()
      True
    """
    return jax.process_index() == 0


def is_key(x: Any) -> bool:
    """Whether ``x`` holds typed PRNG keys."""
    dtype = getattr(x, "dtype", None)
    return dtype is not None and jax.dtypes.issubdtype(dtype, jax.dtypes.prng_key)


# Launcher variables that say "this process is one of several".
_CLUSTER_SIZE_VARS = ("SLURM_NTASKS", "OMPI_COMM_WORLD_SIZE", "PMI_SIZE")


def maybe_initialize_distributed(environ: Mapping[str, str] | None = None) -> bool:
    """Calls ``jax.distributed.initialize()`` when launched as one of several.

    Call it first thing, before any JAX computation. It initializes when
    ``JAX_COORDINATOR_ADDRESS`` is set (passing on ``JAX_NUM_PROCESSES`` and
    ``JAX_PROCESS_ID``), or when Slurm, Open MPI or MPICH report more than one
    task; otherwise it does nothing. ``environ``: default ``os.environ``.

    Returns:
      Whether ``jax.distributed.initialize`` was called.

    Example:
      >>> maybe_initialize_distributed({})  # one process: nothing to do
      False
    """
    env = os.environ if environ is None else environ
    if jax.distributed.is_initialized():
        return False
    if env.get("JAX_COORDINATOR_ADDRESS"):
        names = {"JAX_NUM_PROCESSES": "num_processes", "JAX_PROCESS_ID": "process_id"}
        kwargs = {arg: int(env[key]) for key, arg in names.items() if env.get(key)}
        address = env["JAX_COORDINATOR_ADDRESS"]
        jax.distributed.initialize(coordinator_address=address, **kwargs)
        return True
    if any(int(env.get(k, "1") or "1") > 1 for k in _CLUSTER_SIZE_VARS):
        jax.distributed.initialize()  # JAX reads the launcher's variables
        return True
    return False
