"""Spread the learner axis of a sweep over every device with JAX's own sharding.

A sweep's carry, hparams and metrics all have the learner axis ``[B]``
outermost (``jax.vmap`` over seeds × settings). Sharding that axis over a 1-D
:class:`~jax.sharding.Mesh` named ``"learners"`` lets the same jitted
``vmap`` run with ``B / D`` learners on each of ``D`` devices: learners are
independent, so XLA partitions the program without any communication.

``B`` need not divide ``D``: :func:`pad_learners` repeats the last learner up
to a multiple of ``D`` (a copy of a valid learner computes valid numbers, so
padding never NaNs) and :func:`unpad` drops the copies from the results.

Several processes (hosts): :func:`maybe_initialize_distributed` calls
``jax.distributed.initialize()`` when the launcher set the standard variables,
after which ``jax.devices()`` (hence :func:`learner_mesh`) spans every process.
:func:`shard_learners` then builds global arrays of which each process holds
its own rows; :func:`local_rows` reads those rows back, :func:`gather` brings a
small per-learner array to every host, and :func:`sync_processes` is a
barrier. See ``docs/scaling.md``.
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

LEARNER_AXIS = "learners"

PyTree = TypeVar("PyTree")


def learner_mesh(devices: Sequence[jax.Device] | None = None) -> Mesh:
    """A 1-D mesh with axis ``"learners"`` over ``devices``.

    Args:
      devices: the devices to spread learners over (default ``jax.devices()``:
        every device of every process).

    Returns:
      A :class:`~jax.sharding.Mesh` of shape ``(len(devices),)``.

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
    """The sharding of an array whose leading axis is the learner axis.

    Args:
      mesh: a mesh from :func:`learner_mesh`.

    Returns:
      ``NamedSharding(mesh, P("learners"))`` (trailing axes replicated).

    Example:
      >>> learner_sharding(learner_mesh()).spec == PartitionSpec("learners")
      True
    """
    return NamedSharding(mesh, PartitionSpec(LEARNER_AXIS))


def num_learners(tree: Any) -> int:
    """The common leading (learner) dimension of every leaf of ``tree``.

    Args:
      tree: a pytree of arrays batched over learners.

    Returns:
      ``B``.

    Raises:
      ValueError: the tree has no leaves, a 0-d leaf, or leaves that disagree.

    Example:
      >>> num_learners({"w": np.zeros((6, 3)), "t": np.zeros(6)})
      6
    """
    sizes = {np.shape(x)[0] if np.ndim(x) else None for x in jax.tree.leaves(tree)}
    if not sizes or None in sizes or len(sizes) != 1:
        raise ValueError(f"leaves need one common leading axis, found {sizes}")
    return sizes.pop()


def pad_learners(tree: PyTree, multiple: int) -> tuple[PyTree, int]:
    """Pads the learner axis to a multiple of ``multiple`` with the last learner.

    The padding copies learner ``B - 1`` (keys included), so a padded learner
    computes exactly what a real one does: valid numbers, no NaN, no fault.

    Args:
      tree: a pytree with leading learner axis ``[B]`` (typed PRNG keys work).
      multiple: e.g. the device count.

    Returns:
      ``(padded, B)``: the tree with ``ceil(B / multiple) * multiple``
      learners, and the real count ``B`` to pass to :func:`unpad`.

    Example:
      >>> padded, real = pad_learners({"x": np.arange(5)}, 4)
      >>> padded["x"].tolist(), real
      ([0, 1, 2, 3, 4, 4, 4, 4], 5)
    """
    if not isinstance(multiple, int) or multiple < 1:
        raise ValueError(f"multiple must be an int >= 1, got {multiple!r}")
    real = num_learners(tree)
    pad = -real % multiple
    if pad == 0:
        return tree, real
    index = np.concatenate([np.arange(real), np.full(pad, real - 1)])
    return jax.tree.map(lambda x: x[index], tree), real


def unpad(tree: PyTree, num_real: int) -> PyTree:
    """Drops the padded learners: keeps the first ``num_real`` along axis 0.

    Args:
      tree: a padded pytree (arrays or NumPy arrays), e.g. metrics.
      num_real: the count :func:`pad_learners` returned.

    Returns:
      The tree restricted to the real learners.

    Example:
      >>> unpad({"x": np.arange(8)}, 5)["x"].tolist()
      [0, 1, 2, 3, 4]
    """
    return jax.tree.map(lambda x: x[:num_real], tree)


def shard_learners(tree: PyTree, mesh: Mesh) -> PyTree:
    """Places every leaf with its leading axis split over the mesh's devices.

    Arrays already laid out that way are returned as they are (no copy), so
    it is cheap to call on every carry, e.g. after a checkpoint restore.

    Args:
      tree: a pytree whose leaves' leading dimension is a multiple of
        ``mesh.size`` (see :func:`pad_learners`); typed PRNG keys work.
      mesh: a mesh from :func:`learner_mesh`.

    Returns:
      The tree, every leaf a ``jax.Array`` with
      ``NamedSharding(mesh, P("learners"))``.

    Example:
      >>> x = shard_learners(np.arange(4.0), learner_mesh())
      >>> x.sharding.spec == PartitionSpec("learners")
      True
    """
    sharding = learner_sharding(mesh)
    size = num_learners(tree)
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
    is_key = _is_key(x)
    impl = jax.random.key_impl(x) if is_key else None
    data = np.asarray(jax.random.key_data(x) if is_key else x)
    out = jax.make_array_from_callback(data.shape, sharding, lambda i: data[i])
    return jax.random.wrap_key_data(out, impl=impl) if is_key else out


def local_rows(tree: Any) -> tuple[np.ndarray, Any]:
    """The learner rows this process holds, as host arrays.

    Every leaf must be split along its leading axis only (as
    :func:`shard_learners` lays it out), the same way for every leaf. Rows held
    by several of this process's devices are read once.

    Args:
      tree: a pytree of ``jax.Array`` s with leading learner axis ``[B]``.

    Returns:
      ``(rows, local)``: the sorted global indices of this process's rows, and
      the tree with every leaf restricted to those rows (NumPy; typed keys as
      their key data). With one process, ``rows`` is ``arange(B)``.

    Example:
      >>> rows, local = local_rows(shard_learners(np.arange(4.0), learner_mesh()))
      >>> rows.tolist(), local.tolist()
      ([0, 1, 2, 3], [0.0, 1.0, 2.0, 3.0])
    """
    found = None

    def rows_of(x):
        nonlocal found
        if _is_key(x):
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

    Called before each cross-process collective of this module. The CPU
    collectives (Gloo) give a late peer only 30 s, at the first collective
    and at each one after, and processes drift further apart than that
    when one compiles or writes a checkpoint on a loaded machine (seen with
    four test workers on two cores: ``GetKeyValue() timed out``). This
    barrier waits up to :data:`ALIGN_TIMEOUT_S` instead, so the collective
    starts with every process present. A no-op with one process.

    It uses the distributed client of ``jax.distributed.initialize``
    (``jax._src.distributed.global_state.client``: not public, but what
    orbax's own multi-host barriers call).
    """
    if jax.process_count() == 1:
        return
    client = jax_distributed.global_state.client
    if client is not None:
        client.wait_at_barrier(
            f"acerjax/align/{next(_barriers)}", ALIGN_TIMEOUT_S * 1000
        )


def gather(tree: PyTree) -> PyTree:
    """Every host gets the whole of each (global) array: NumPy copies.

    Meant for small per-learner arrays (episode counts, flags): it moves every
    byte to every host. With one process it is ``jax.device_get``.

    Args:
      tree: a pytree of ``jax.Array`` s (global or not) or NumPy arrays.

    Returns:
      The tree with NumPy leaves of the same shapes.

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

    A no-op with one process. It is ``multihost_utils.sync_global_devices``: a
    tiny all-reduce over every device, which also checks that every process
    reached the *same* barrier.

    Args:
      name: the same string on every process.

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


def _is_key(x: Any) -> bool:
    dtype = getattr(x, "dtype", None)
    return dtype is not None and jax.dtypes.issubdtype(dtype, jax.dtypes.prng_key)


# Launcher variables that say "this process is one of several".
_CLUSTER_SIZE_VARS = ("SLURM_NTASKS", "OMPI_COMM_WORLD_SIZE", "PMI_SIZE")


def maybe_initialize_distributed(environ: Mapping[str, str] | None = None) -> bool:
    """Calls ``jax.distributed.initialize()`` when launched as one of several.

    Call it first thing in a script, before any JAX computation. It initializes
    when ``JAX_COORDINATOR_ADDRESS`` is set (then ``JAX_NUM_PROCESSES`` and
    ``JAX_PROCESS_ID`` are passed on), or when a cluster launcher JAX detects
    (Slurm, Open MPI, MPICH) reports more than one task; otherwise it does
    nothing, so a single-host run needs no flag.

    Args:
      environ: the environment to read (default ``os.environ``).

    Returns:
      Whether ``jax.distributed.initialize`` was called.

    Example:
      >>> maybe_initialize_distributed({})  # one process: nothing to do
      False
    """
    env = os.environ if environ is None else environ
    if jax.distributed.is_initialized():
        return False
    address = env.get("JAX_COORDINATOR_ADDRESS")
    if address:
        kwargs = {"coordinator_address": address}
        for key, arg in (
            ("JAX_NUM_PROCESSES", "num_processes"),
            ("JAX_PROCESS_ID", "process_id"),
        ):
            if env.get(key):
                kwargs[arg] = int(env[key])
        jax.distributed.initialize(**kwargs)
        return True
    if any(int(env.get(k, "1") or "1") > 1 for k in _CLUSTER_SIZE_VARS):
        jax.distributed.initialize()  # JAX reads the launcher's variables
        return True
    return False


__all__ = [
    "LEARNER_AXIS",
    "gather",
    "is_primary",
    "learner_mesh",
    "learner_sharding",
    "local_rows",
    "maybe_initialize_distributed",
    "num_learners",
    "pad_learners",
    "shard_learners",
    "sync_processes",
    "unpad",
]
