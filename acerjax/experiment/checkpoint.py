"""Pytree checkpoints on orbax, with the checks orbax leaves to its user.

A checkpoint is an orbax ``Composite`` of two items: ``state/``, the leaves as
a flat dict (``leaf_<i>``, typed PRNG keys as their key data) with the sha256
of each leaf's rows (``sha_<i>``, ``uint8[rows, 32]``), and ``manifest/``,
JSON: per leaf its key path, shape, dtype and PRNG implementation, the run's
configuration, its fingerprint and small metadata (e.g. the chunk). orbax
does the atomic commit, keep-N, listing and multi-host writes (each process
its own shards of the data and of their checksums). This module refuses a
checkpoint that must not be resumed: a partial, corrupt, foreign
(configuration) or differently structured one, with a message that says
which; the processes agree on the verdict before any goes on. The tree
structure and static fields come from the template given to
:func:`restore_checkpoint`; weak types are not stored.
"""

from __future__ import annotations

import hashlib
import os
import pathlib
from collections.abc import Mapping
from typing import Any, TypeVar

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp

from acerjax.acer.config import check_int
from acerjax.experiment.fingerprint import (
    config_differences,
    config_fingerprint,
    describe_config,
)
from acerjax.experiment.sharding import gather, is_key, local_rows

FORMAT = "acerjax-checkpoint-v2"
STATE, MANIFEST = "state", "manifest"
STEP_PREFIX = "chunk"
DIGEST = 32  # bytes of a sha256

PyTree = TypeVar("PyTree")


class CheckpointError(RuntimeError):
    """A checkpoint is missing, partial, corrupt or from a different run."""


def _checkpointer() -> ocp.Checkpointer:
    # The items' handlers named, so that orbax can read each item's metadata.
    return ocp.Checkpointer(
        ocp.CompositeCheckpointHandler(
            **{
                STATE: ocp.StandardCheckpointHandler(),
                MANIFEST: ocp.JsonCheckpointHandler(),
            }
        )
    )


def save_checkpoint(
    path: str | os.PathLike,
    state: Any,
    *,
    config: Any,
    metadata: Mapping[str, Any] | None = None,
) -> pathlib.Path:
    """Writes ``state`` to a new checkpoint directory ``path``, atomically.

    ``state`` is any pytree of arrays (jax, NumPy, typed PRNG keys) and
    scalars; ``config`` the run's configuration (see
    :func:`~acerjax.experiment.fingerprint.describe_config`); ``metadata``
    small JSON extras (e.g. ``{"chunk": 3}``) for :func:`read_manifest`. With
    several processes each calls it alike and writes its own shards. Returns
    the committed directory; raises :class:`CheckpointError` if it exists.

    Example:
      >>> import tempfile
      >>> d = pathlib.Path(tempfile.mkdtemp()) / "ckpt"
      >>> tree = {"w": jnp.arange(3.0), "key": jax.random.key(0)}
      >>> _ = save_checkpoint(d, tree, config={"lr": 0.1})
      >>> back = restore_checkpoint(d, tree, config={"lr": 0.1})
      >>> bool((back["w"] == tree["w"]).all()), back["key"].dtype
      (True, key<fry>)
    """
    final = pathlib.Path(path).resolve()
    if final.exists():
        raise CheckpointError(f"cannot save: checkpoint {final} already exists")
    with _checkpointer() as ckptr:
        ckptr.save(final, args=_save_args(state, config, metadata))
    return final


def _save_args(state: Any, config: Any, metadata: Mapping[str, Any] | None):
    """The two orbax items of a checkpoint of ``state`` (see the module doc)."""
    leaves, arrays, host = [], {}, {}
    for i, (p, leaf) in enumerate(jax.tree_util.tree_flatten_with_path(state)[0]):
        impl = str(jax.random.key_impl(leaf)) if is_key(leaf) else None
        value = jax.random.key_data(leaf) if impl else leaf
        is_global = (
            isinstance(value, jax.Array)
            and not value.is_fully_addressable
            and value.ndim > 0
        )
        if is_global:  # several processes write their own rows
            arrays[f"leaf_{i:05d}"] = value
            if value.size:
                arrays[f"sha_{i:05d}"] = _global_digests(value)
        elif isinstance(value, jax.Array):
            # A global 0-d leaf is replicated: any shard is all of it.
            full = value.is_fully_addressable
            host[i] = value if full else value.addressable_shards[0].data
        else:
            # What the leaf becomes as a jax.Array (Python scalars get JAX's
            # default dtypes), so that it restores as a JAX-built template has.
            arr = np.asarray(value)
            host[i] = value = arr.astype(jax.dtypes.canonicalize_dtype(arr.dtype))
        leaves.append(
            {
                "path": jax.tree_util.keystr(p),
                "shape": list(np.shape(leaf)),
                "dtype": str(leaf.dtype if impl else value.dtype),
                "key_impl": impl,
                "stored_shape": list(np.shape(value)),
                "stored_dtype": str(value.dtype),
                "global": is_global,
            }
        )
    # One device_get: a single host sync, not one per leaf.
    for i, value in zip(host, jax.device_get(list(host.values())), strict=True):
        arr = np.asarray(value, order="C")
        if arr.size:  # orbax refuses zero-size arrays; the manifest says it all
            arrays[f"leaf_{i:05d}"] = arr
            arrays[f"sha_{i:05d}"] = _row_digests(arr)
    manifest = {
        "format": FORMAT,
        "config_fingerprint": config_fingerprint(config),
        "config": describe_config(config),
        "metadata": dict(metadata or {}),
        "processes": jax.process_count(),
        "leaves": leaves,
    }
    return ocp.args.Composite(
        **{STATE: ocp.args.StandardSave(arrays), MANIFEST: ocp.args.JsonSave(manifest)}
    )


def read_manifest(path: str | os.PathLike) -> dict[str, Any]:
    """Reads and sanity-checks a checkpoint's manifest.

    Returns:
      The manifest dict: ``format``, ``config_fingerprint``, ``config``,
      ``metadata``, ``processes`` and ``leaves``.

    Raises:
      CheckpointError: no checkpoint at ``path``, a partial (no manifest) or
        a corrupt (unreadable manifest) one.

    Example:
      >>> import tempfile
      >>> d = pathlib.Path(tempfile.mkdtemp()) / "ckpt"
      >>> _ = save_checkpoint(d, {"x": 1}, config="toy", metadata={"chunk": 4})
      >>> read_manifest(d)["metadata"]
      {'chunk': 4}
    """
    path = pathlib.Path(path)
    if not path.is_dir():
        raise CheckpointError(f"no checkpoint at {path}")
    if (path / "manifest.json").is_file():
        raise CheckpointError(
            f"checkpoint {path} is in an older acerjax format (manifest.json), "
            "which this version does not read; move it away to start afresh"
        )
    if not (path / MANIFEST).is_dir():
        raise CheckpointError(
            f"partial checkpoint {path}: {MANIFEST}/ is missing (the save was "
            "interrupted before it was committed); refusing to restore it"
        )
    try:
        with _checkpointer() as ckptr:
            args = ocp.args.Composite(**{MANIFEST: ocp.args.JsonRestore()})
            manifest = ckptr.restore(path, args=args)[MANIFEST]
    except Exception as e:  # orbax raises many types on a bad file
        raise CheckpointError(
            f"corrupt checkpoint {path}: bad {MANIFEST}: {type(e).__name__}: {e}"
        ) from e
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT:
        raise CheckpointError(
            f"corrupt checkpoint {path}: {MANIFEST} is not a {FORMAT} manifest"
        )
    return manifest


def check_config(
    path: str | os.PathLike, config: Any, manifest: Mapping[str, Any] | None = None
) -> None:
    """Refuses a checkpoint written under another configuration.

    :func:`restore_checkpoint` does this too; calling it first fails before
    building templates (tracing a learner takes seconds). ``manifest``: the
    checkpoint's, if already read.

    Raises:
      CheckpointError: the fingerprints differ (the message names the
        differing fields), or the checkpoint is missing or partial.

    Example:
      >>> import tempfile
      >>> d = pathlib.Path(tempfile.mkdtemp()) / "ckpt"
      >>> _ = save_checkpoint(d, {"x": 1}, config={"lr": 0.1})
      >>> check_config(d, {"lr": 0.1})  # no exception: same configuration
    """
    manifest = read_manifest(path) if manifest is None else manifest
    wanted, found = config_fingerprint(config), manifest.get("config_fingerprint")
    if found != wanted:
        diffs = config_differences(manifest.get("config"), describe_config(config))
        raise CheckpointError(
            f"checkpoint {pathlib.Path(path).resolve()} was written by a different "
            f"configuration (fingerprint {str(found)[:12]}, this run {wanted[:12]}); "
            f"differing fields: {'; '.join(diffs) or 'none recorded'}"
        )


def restore_checkpoint(
    path: str | os.PathLike,
    like: PyTree,
    *,
    config: Any,
    sharding: Any = None,
) -> PyTree:
    """Restores a checkpoint into the structure of ``like``, verifying it.

    Args:
      path: a checkpoint directory (:func:`save_checkpoint`, or a step of
        :class:`CheckpointStore`).
      like: a template with the saved structure: the pytree, or
        ``jax.eval_shape`` of the function that builds it.
      config: the current run's configuration; its fingerprint must match.
      sharding: one ``jax.sharding.Sharding`` for every leaf, or a pytree of
        them (or of ``None``: the default device) shaped like ``like``. With
        several processes each then reads and checks only its own rows of a
        leaf they wrote together; other leaves each reads whole.

    Returns:
      ``like``'s structure with ``jax.Array`` leaves (typed keys of their
      saved implementation), equal bit for bit to the saved ones.

    Raises:
      CheckpointError: the checkpoint is missing, partial, corrupt (a row
        differs from its checksum, an array is unreadable), from another
        configuration or of another structure; with several processes, on
        every process if any one finds a corrupt row.

    Example:
      >>> import tempfile
      >>> d = pathlib.Path(tempfile.mkdtemp()) / "ckpt"
      >>> _ = save_checkpoint(d, {"x": jnp.ones(2)}, config={"lr": 0.1})
      >>> try:
      ...     restore_checkpoint(d, {"x": jnp.ones(2)}, config={"lr": 0.2})
      ... except CheckpointError as e:
      ...     print(str(e).split("; ")[-1])
      differing fields: lr: 0.1 -> 0.2
    """
    path = pathlib.Path(path).resolve()
    manifest = read_manifest(path)
    check_config(path, config, manifest)
    saved = manifest["leaves"]
    flat, treedef = jax.tree_util.tree_flatten_with_path(like)
    _check_structure(path, saved, [_describe_leaf(p, x) for p, x in flat])
    if sharding is None or isinstance(sharding, jax.sharding.Sharding):
        places = [sharding] * len(saved)
    else:
        places = treedef.flatten_up_to(sharding)
    # A leaf several processes wrote is read as shards where a sharding says
    # where; anything else every process reads whole.
    multi = jax.process_count() > 1
    shardings = [
        s if multi and e["global"] else None for s, e in zip(places, saved, strict=True)
    ]
    arrays, digests = _read_arrays(path, saved, shardings)
    error = None
    for i, (arr, sha) in enumerate(zip(arrays, digests, strict=True)):
        row = _first_altered_row(arr, sha)
        if row is not None:
            error = (
                f"corrupt checkpoint {path}: leaf {i} {saved[i]['path']} does not "
                "match its sha256 checksum (the array data was altered)"
                + (f", in row {row}" if row >= 0 else "")
            )
            break
    # With several processes a corrupt row seen by one stops them all.
    _agree(error, f"corrupt checkpoint {path}")
    leaves = []
    for i, (arr, entry) in enumerate(zip(arrays, saved, strict=True)):
        if shardings[i] is None:
            arr = _place(arr, places[i])
        if entry["key_impl"] is not None:
            arr = jax.random.wrap_key_data(arr, impl=entry["key_impl"])
        if [list(arr.shape), str(arr.dtype)] != [entry["shape"], entry["dtype"]]:
            raise CheckpointError(
                f"corrupt checkpoint {path}: leaf {i} {entry['path']} decodes to "
                f"{arr.dtype}{list(arr.shape)}, the manifest says "
                f"{entry['dtype']}{entry['shape']}"
            )
        leaves.append(arr)
    return jax.tree_util.tree_unflatten(treedef, leaves)


def _agree(error: str | None, what: str) -> None:
    """Every process raises if any has an ``error`` (a barrier, too).

    The one that failed raises its ``error``; the others ``what`` and the
    failed processes' indices.
    """
    failed = np.asarray([error is not None], np.int32)
    if jax.process_count() > 1:
        failed = gather(failed)
    if error is not None:
        raise CheckpointError(error)
    if failed.any():
        which = np.flatnonzero(failed).tolist()
        raise CheckpointError(f"{what}: process(es) {which} failed (see their log)")


class CheckpointStore:
    """Per-chunk checkpoints in a directory: orbax's ``CheckpointManager``.

    ``<directory>/chunk_000007/`` is the checkpoint taken after chunk 7
    (0-based). orbax commits each save atomically, never lists an unfinished
    one, removes what a killed save left when the store is opened, keeps the
    newest ``keep``, and does the barriers of several processes (each makes
    the same calls).

    Example:
      >>> import tempfile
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
        """Opens (and creates) ``directory``; :meth:`save` keeps ``keep`` >= 1."""
        check_int("keep", keep)
        self.directory = pathlib.Path(directory).resolve()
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
            item_names=(STATE, MANIFEST),
        )

    def close(self) -> None:
        """Waits for orbax's background work and releases it."""
        self._manager.close()

    def __enter__(self) -> CheckpointStore:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def path(self, chunk: int) -> pathlib.Path:
        """The directory of the checkpoint taken after ``chunk``."""
        return self.directory / f"{STEP_PREFIX}_{chunk:06d}"

    def chunks(self) -> list[int]:
        """The chunks that have a committed checkpoint, ascending."""
        self._manager.reload()
        return sorted(self._manager.all_steps())

    def latest(self) -> int | None:
        """The newest committed chunk, or ``None`` when there is none."""
        return max(self.chunks(), default=None)

    def save(self, chunk: int, state: Any, *, config: Any) -> pathlib.Path:
        """Commits the checkpoint of ``chunk``; returns its directory.

        Raises:
          CheckpointError: the checkpoint of ``chunk`` exists already.
        """
        args = _save_args(state, config, {"chunk": chunk})
        try:
            self._manager.save(chunk, args=args, force=True)
        except ocp.checkpoint_manager.StepAlreadyExistsError as e:
            raise CheckpointError(
                f"cannot save: checkpoint {self.path(chunk)} already exists"
            ) from e
        self._manager.wait_until_finished()
        return self.path(chunk)

    def restore(
        self, chunk: int, like: PyTree, *, config: Any, sharding: Any = None
    ) -> PyTree:
        """:func:`restore_checkpoint` of ``chunk``'s checkpoint.

        Raises:
          CheckpointError: as :func:`restore_checkpoint`, or the manifest names
            another chunk (a renamed checkpoint).
        """
        path = self.path(chunk)
        recorded = read_manifest(path)["metadata"].get("chunk")
        if recorded != chunk:
            raise CheckpointError(
                f"corrupt checkpoint {path}: its manifest is for chunk {recorded}"
            )
        return restore_checkpoint(path, like, config=config, sharding=sharding)


# --- helpers ----------------------------------------------------------------


def _row_digests(arr: np.ndarray) -> np.ndarray:
    """``uint8[rows, 32]``: the sha256 of each row (``[32]`` for a 0-d array)."""
    arr = np.asarray(arr, order="C")
    rows = arr.reshape(1, -1) if arr.ndim == 0 else arr.reshape(arr.shape[0], -1)
    out = np.empty((rows.shape[0], DIGEST), np.uint8)
    for r, row in enumerate(rows):
        out[r] = np.frombuffer(hashlib.sha256(row.view(np.uint8)).digest(), np.uint8)
    return out[0] if arr.ndim == 0 else out


def _global_digests(x: jax.Array) -> jax.Array:
    """Row digests of a global array: a global array split like it by rows."""
    rows, local = local_rows(x)  # refuses a leaf split along a trailing axis
    digests = _row_digests(local)
    spec = x.sharding.spec
    row_spec = jax.sharding.PartitionSpec(spec[0] if spec else None)

    def block(index):
        start, stop, _ = index[0].indices(x.shape[0])
        at = int(np.searchsorted(rows, start))
        return digests[at : at + stop - start]

    sharding = jax.sharding.NamedSharding(x.sharding.mesh, row_spec)
    return jax.make_array_from_callback((x.shape[0], DIGEST), sharding, block)


def _describe_leaf(path: Any, leaf: Any) -> dict[str, Any]:
    """A template leaf's key path, shape and (canonical) dtype."""
    if not (hasattr(leaf, "dtype") and hasattr(leaf, "shape")):
        leaf = jax.eval_shape(jnp.asarray, leaf)  # a Python scalar
    dtype = leaf.dtype if is_key(leaf) else jax.dtypes.canonicalize_dtype(leaf.dtype)
    return {
        "path": jax.tree_util.keystr(path),
        "shape": list(leaf.shape),
        "dtype": str(dtype),
    }


def _read_arrays(
    path: pathlib.Path, saved: list[dict[str, Any]], shardings: list[Any]
) -> tuple[list[Any], list[Any]]:
    """Each leaf's stored array and row digests (``None``: an empty leaf).

    Host arrays where ``shardings[i]`` is ``None``, else global arrays.
    """
    if not (path / STATE).is_dir():
        raise CheckpointError(f"corrupt checkpoint {path}: {STATE}/ is missing")
    try:
        with _checkpointer() as ckptr:
            on_disk = ckptr.metadata(path).item_metadata[STATE]
            on_disk = dict(getattr(on_disk, "tree", on_disk))
            # What is on disk is what is read (an explicit target: orbax
            # refuses a multi-process checkpoint otherwise), so that the
            # checks below compare it with the manifest.
            targets = {}
            for name, meta in on_disk.items():
                s = shardings[int(name.rsplit("_", 1)[1])]
                targets[name] = (
                    np.empty(meta.shape, meta.dtype)
                    if s is None
                    else jax.ShapeDtypeStruct(meta.shape, meta.dtype, sharding=s)
                )
            args = ocp.args.Composite(**{STATE: ocp.args.StandardRestore(targets)})
            found = ckptr.restore(path, args=args)[STATE]
    except Exception as e:  # orbax/tensorstore raise many types
        raise CheckpointError(
            f"corrupt checkpoint {path}: orbax could not read the arrays: "
            f"{type(e).__name__}: {e}"
        ) from e
    arrays, digests = [], []
    for i, e in enumerate(saved):
        arr, sha = found.get(f"leaf_{i:05d}"), found.get(f"sha_{i:05d}")
        want = [e["stored_shape"], e["stored_dtype"]]
        if arr is None and int(np.prod(want[0])) == 0:
            arr = np.zeros(*want)
        elif arr is None or (sha is None and arr.size):
            raise CheckpointError(
                f"corrupt checkpoint {path}: leaf {i} {e['path']} is missing "
                f"from {STATE}/"
            )
        if shardings[i] is None:
            arr = np.asarray(arr)
        if [list(arr.shape), str(arr.dtype)] != want:
            raise CheckpointError(
                f"corrupt checkpoint {path}: leaf {i} {e['path']} was read as "
                f"{arr.dtype}{list(arr.shape)}, the manifest says {want[1]}{want[0]}"
            )
        arrays.append(arr)
        digests.append(sha)
    return arrays, digests


def _first_altered_row(arr: Any, sha: Any) -> int | None:
    """The first altered row (-1: the whole leaf), of this process's rows."""
    if sha is None:  # an empty leaf
        return None
    if isinstance(arr, np.ndarray):
        rows, block, sha = np.arange(len(arr) if arr.ndim else 0), arr, np.asarray(sha)
    else:
        rows, (block, sha) = local_rows((arr, sha))
    got = _row_digests(block)
    if got.shape != sha.shape or (block.ndim == 0 and (got != sha).any()):
        return -1
    bad = np.flatnonzero((got != sha).any(axis=-1))
    return int(rows[bad[0]]) if bad.size and block.ndim else None


def _place(arr: np.ndarray, sharding: Any) -> jax.Array:
    """A host array as a ``jax.Array`` laid out by ``sharding`` (or default)."""
    if sharding is None or jax.process_count() == 1:
        return jax.device_put(arr, sharding)
    return jax.make_array_from_callback(arr.shape, sharding, lambda i: arr[i])


def _check_structure(
    path: pathlib.Path, saved: list[dict[str, Any]], expected: list[dict[str, Any]]
) -> None:
    for i, (s, e) in enumerate(zip(saved, expected, strict=False)):
        if any(s[k] != e[k] for k in ("path", "shape", "dtype")):
            raise CheckpointError(
                f"checkpoint {path} does not match the expected pytree: leaf {i} "
                f"is {s['path']} {s['dtype']}{s['shape']} in the checkpoint but "
                f"{e['path']} {e['dtype']}{e['shape']} in the template"
            )
    if len(saved) != len(expected):
        raise CheckpointError(
            f"checkpoint {path} does not match the expected pytree: it has "
            f"{len(saved)} leaves, the template {len(expected)}"
        )
