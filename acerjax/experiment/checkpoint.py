"""One pytree checkpoint on orbax, with the checks orbax leaves to its user.

A checkpoint is an orbax ``Composite`` of two items in a directory ``path``:

* ``state/``: the pytree's leaves as a flat dict (``StandardSave``): leaf ``i``
  as ``leaf_<i>`` (typed PRNG keys as their key data) and, as ``sha_<i>``, the
  sha256 of each of its rows (leading-axis entries; of the whole leaf for a
  0-d one), ``uint8[rows, 32]``;
* ``manifest/``: JSON (``JsonSave``): per leaf its key path, shape, dtype and
  PRNG implementation, plus the run's configuration, its fingerprint and
  small metadata (e.g. the chunk).

orbax makes the save atomic (it writes into a temporary directory and renames
it), and with several processes (``jax.distributed``) every process writes its
own shards, of the data and of their checksums alike, between orbax's
barriers. What this module adds is the refusal of a checkpoint that must not
be resumed: a partial one (no manifest), a corrupt one (bytes that differ
from their checksum, unreadable or missing arrays), one from another
configuration (the fingerprint, naming the differing fields) or of another
structure. On restore with a sharding, each process reads and checks only the
rows it holds, and the processes agree on the verdict before any goes on.

The tree structure itself (dataclass and NamedTuple types, static fields)
comes from the template passed to :func:`restore_checkpoint` (e.g.
``jax.eval_shape`` of the init function): it cannot be rebuilt from files, and
static fields are configuration, which the fingerprint covers. Weak types are
not stored: restored arrays are strongly typed (the runner strips weak types
before it saves).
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

from acerjax.experiment import fingerprint
from acerjax.experiment.sharding import gather

__all__ = [
    "FORMAT",
    "MANIFEST",
    "STATE",
    "CheckpointError",
    "check_config",
    "read_manifest",
    "restore_checkpoint",
    "save_checkpoint",
]

FORMAT = "acerjax-checkpoint-v2"
STATE = "state"
MANIFEST = "manifest"
DIGEST = 32  # bytes of a sha256

PyTree = TypeVar("PyTree")


class CheckpointError(RuntimeError):
    """A checkpoint is missing, partial, corrupt or from a different run."""


def _checkpointer() -> ocp.Checkpointer:
    # The items' handlers named, so that orbax can read each item's metadata.
    handler = ocp.CompositeCheckpointHandler(
        **{
            STATE: ocp.StandardCheckpointHandler(),
            MANIFEST: ocp.JsonCheckpointHandler(),
        }
    )
    return ocp.Checkpointer(handler)


def save_checkpoint(
    path: str | os.PathLike,
    state: Any,
    *,
    config: Any,
    metadata: Mapping[str, Any] | None = None,
) -> pathlib.Path:
    """Writes ``state`` to a new checkpoint directory ``path``, atomically.

    With several processes every process calls it with the same (global)
    arrays; each writes its own shards.

    Args:
      path: the directory to create; it must not exist yet.
      state: any pytree of arrays (jax, NumPy, typed PRNG keys) and scalars.
      config: the run's configuration (anything
        :func:`~acerjax.experiment.fingerprint.describe_config` accepts); its
        description and fingerprint go into the manifest.
      metadata: small JSON-serialisable extras (e.g. ``{"chunk": 3}``), given
        back by :func:`read_manifest`.

    Returns:
      The committed checkpoint directory.

    Raises:
      CheckpointError: ``path`` already exists.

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
        ckptr.save(final, args=save_args(state, config=config, metadata=metadata))
    return final


def save_args(
    state: Any, *, config: Any, metadata: Mapping[str, Any] | None = None
) -> ocp.args.Composite:
    """The orbax items of a checkpoint of ``state`` (see the module doc)."""
    description = fingerprint.describe_config(config)
    leaves, arrays = _encode(state)
    manifest = {
        "format": FORMAT,
        "config_fingerprint": fingerprint.fingerprint_of_description(description),
        "config": description,
        "metadata": dict(metadata or {}),
        "processes": jax.process_count(),
        "leaves": leaves,
    }
    return ocp.args.Composite(
        **{STATE: ocp.args.StandardSave(arrays), MANIFEST: ocp.args.JsonSave(manifest)}
    )


def read_manifest(path: str | os.PathLike) -> dict[str, Any]:
    """Reads and sanity-checks a checkpoint's manifest.

    Args:
      path: a checkpoint directory written by :func:`save_checkpoint`.

    Returns:
      The manifest dict: ``format``, ``config_fingerprint``, ``config``,
      ``metadata``, ``processes`` and ``leaves``.

    Raises:
      CheckpointError: no checkpoint at ``path``, no manifest (a partial
        checkpoint) or an unreadable manifest (a corrupt one).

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
            items = ckptr.restore(
                path, args=ocp.args.Composite(**{MANIFEST: ocp.args.JsonRestore()})
            )
        manifest = items[MANIFEST]
    except Exception as e:  # orbax raises many types on a bad file
        raise CheckpointError(
            f"corrupt checkpoint {path}: bad {MANIFEST}: {type(e).__name__}: {e}"
        ) from e
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT:
        raise CheckpointError(
            f"corrupt checkpoint {path}: {MANIFEST} is not a {FORMAT} manifest"
        )
    return manifest


def check_config(path: str | os.PathLike, config: Any) -> None:
    """Refuses a checkpoint written under another configuration.

    :func:`restore_checkpoint` does this too; calling it first lets a caller
    fail before building templates (tracing a learner takes seconds).

    Args:
      path: a checkpoint directory.
      config: the current run's configuration.

    Raises:
      CheckpointError: the fingerprints differ (the message lists the
        differing fields), or the checkpoint is missing or partial.

    Example:
      >>> import tempfile
      >>> d = pathlib.Path(tempfile.mkdtemp()) / "ckpt"
      >>> _ = save_checkpoint(d, {"x": 1}, config={"lr": 0.1})
      >>> check_config(d, {"lr": 0.1})  # no exception: same configuration
    """
    path = pathlib.Path(path).resolve()
    _check_config(path, read_manifest(path), config)


def restore_checkpoint(
    path: str | os.PathLike,
    like: PyTree,
    *,
    config: Any,
    sharding: Any = None,
) -> PyTree:
    """Restores a checkpoint into the structure of ``like``, verifying it.

    Args:
      path: a checkpoint directory written by :func:`save_checkpoint` (or a
        step of :class:`~acerjax.experiment.store.CheckpointStore`).
      like: a template with the saved pytree's structure: the pytree itself,
        or ``jax.eval_shape`` of the function that builds it. Only structure,
        shapes and dtypes are read.
      config: the current run's configuration; it must have the fingerprint
        stored in the checkpoint.
      sharding: where the leaves go: one ``jax.sharding.Sharding`` for every
        leaf, or a pytree of them (or of ``None``) with ``like``'s structure;
        ``None`` puts a leaf on the default device. With several processes
        and a sharding, each process reads and checks only the rows it holds
        of a leaf that several processes wrote; any other leaf every process
        reads (and checks) whole.

    Returns:
      A pytree with ``like``'s structure whose leaves are ``jax.Array`` s
      (typed PRNG keys as typed keys of their saved implementation), equal bit
      for bit to the saved ones.

    Raises:
      CheckpointError: the checkpoint is missing, partial, corrupt (a row's
        bytes differ from their checksum, an array file is unreadable), from a
        different configuration, or of a different structure than ``like``.
        With several processes, every process raises if any one finds a
        corrupt row.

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
    _check_config(path, manifest, config)
    expected, treedef = _describe_template(like)
    saved = manifest["leaves"]
    _check_structure(path, saved, expected)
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
    for i, entry in enumerate(saved):
        row = _first_altered_row(arrays[i], digests[i])
        if row is not None:
            error = (
                f"corrupt checkpoint {path}: leaf {i} {entry['path']} does not "
                "match its sha256 checksum (the array data was altered)"
                + (f", in row {row}" if row >= 0 else "")
            )
            break
    # With several processes a corrupt row seen by one stops them all.
    agree(error, f"corrupt checkpoint {path}")
    leaves = []
    for arr, entry, s, place, want in zip(
        arrays, saved, shardings, places, expected, strict=True
    ):
        if s is None:
            arr = _place(arr, place)
        if entry["key_impl"] is not None:
            arr = jax.random.wrap_key_data(arr, impl=entry["key_impl"])
        if (list(arr.shape), str(arr.dtype)) != (want["shape"], want["dtype"]):
            raise CheckpointError(
                f"corrupt checkpoint {path}: leaf {len(leaves)} {entry['path']} "
                f"decodes to {arr.dtype}{list(arr.shape)}, the manifest says "
                f"{entry['dtype']}{entry['shape']}"
            )
        leaves.append(arr)
    return jax.tree_util.tree_unflatten(treedef, leaves)


def agree(error: str | None, what: str) -> None:
    """All processes raise if any failed (several processes; else just this).

    It is also a barrier: no process goes on before every one has got here.

    Args:
      error: what went wrong on this process, or ``None``.
      what: the start of the message of processes that did not fail.

    Raises:
      CheckpointError: ``error`` on the process that failed, ``what`` and the
        failed processes' indices on the others.
    """
    failed = np.asarray([error is not None], np.int32)
    if jax.process_count() > 1:
        failed = gather(failed)
    if error is not None:
        raise CheckpointError(error)
    if failed.any():
        which = np.flatnonzero(failed).tolist()
        raise CheckpointError(f"{what}: process(es) {which} failed (see their log)")


# --- encoding ---------------------------------------------------------------


def _is_key(x: Any) -> bool:
    dtype = getattr(x, "dtype", None)
    return dtype is not None and jax.dtypes.issubdtype(dtype, jax.dtypes.prng_key)


def _row_digests(arr: np.ndarray) -> np.ndarray:
    """``uint8[rows, 32]``: the sha256 of each row (``[32]`` for a 0-d array)."""
    arr = np.asarray(arr, order="C")
    rows = arr.reshape(1, -1) if arr.ndim == 0 else arr.reshape(arr.shape[0], -1)
    out = np.empty((rows.shape[0], DIGEST), np.uint8)
    for r, row in enumerate(rows):
        out[r] = np.frombuffer(hashlib.sha256(row.view(np.uint8)).digest(), np.uint8)
    return out[0] if arr.ndim == 0 else out


def _global_digests(x: jax.Array) -> jax.Array:
    """The row digests of a global array, computed where its rows live.

    Each process hashes the rows of its own shards; the digests are a global
    ``uint8[rows, 32]`` array laid out like ``x``, so orbax writes each
    process's digests next to its data.
    """
    blocks = {}
    for shard in x.addressable_shards:
        (start, stop, _), *rest = (
            i.indices(n) for i, n in zip(shard.index, x.shape, strict=True)
        )
        if any(r != (0, n, 1) for r, n in zip(rest, x.shape[1:], strict=True)):
            raise ValueError(
                f"cannot checksum a leaf {x.shape} split along a trailing axis; "
                "multi-process checkpoints need leaves split by rows"
            )
        if (start, stop) not in blocks:
            blocks[(start, stop)] = _row_digests(np.asarray(shard.data))
    spec = getattr(x.sharding, "spec", None)
    sharding = (
        jax.sharding.NamedSharding(x.sharding.mesh, jax.sharding.PartitionSpec(spec[0]))
        if spec
        else x.sharding
    )

    def rows(index):
        start, stop, _ = index[0].indices(x.shape[0])
        return blocks[(start, stop)]

    return jax.make_array_from_callback((x.shape[0], DIGEST), sharding, rows)


def _encode(state: Any) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """Manifest entries, and the arrays and row digests to save."""
    flat = jax.tree_util.tree_flatten_with_path(state)[0]
    host_values, host_at = [], []
    entries, arrays = [], {}
    for i, (p, leaf) in enumerate(flat):
        impl = str(jax.random.key_impl(leaf)) if _is_key(leaf) else None
        value = jax.random.key_data(leaf) if impl else leaf
        is_global = (
            isinstance(value, jax.Array)
            and not value.is_fully_addressable
            and value.ndim > 0
        )
        if is_global:
            arrays[f"leaf_{i:05d}"] = value
            if value.size:
                arrays[f"sha_{i:05d}"] = _global_digests(value)
        else:
            if isinstance(value, jax.Array) and not value.is_fully_addressable:
                value = value.addressable_shards[0].data  # a replicated 0-d leaf
            if not isinstance(value, jax.Array):
                # Store what the leaf becomes as a jax.Array (Python scalars get
                # JAX's default dtypes, float64 is float32 unless x64 is on),
                # so the restored leaf has the dtype a template built by JAX has.
                arr = np.asarray(value)
                value = arr.astype(jax.dtypes.canonicalize_dtype(arr.dtype))
            host_values.append(value)
            host_at.append(i)
        entries.append(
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
    # One device_get for the host leaves: a single host sync, not one per leaf.
    # order="C", not np.ascontiguousarray: that one turns 0-d arrays into 1-d.
    for i, value in zip(host_at, jax.device_get(host_values), strict=True):
        arr = np.asarray(value, order="C")
        # orbax refuses zero-size arrays; their shape and dtype say it all.
        if arr.size:
            arrays[f"leaf_{i:05d}"] = arr
            arrays[f"sha_{i:05d}"] = _row_digests(arr)
    return entries, arrays


def _describe_template(like: Any) -> tuple[list[dict[str, Any]], Any]:
    flat, treedef = jax.tree_util.tree_flatten_with_path(like)
    expected = []
    for p, leaf in flat:
        if hasattr(leaf, "dtype") and hasattr(leaf, "shape"):
            shape, dtype = leaf.shape, leaf.dtype
        else:
            aval = jax.eval_shape(lambda x=leaf: jnp.asarray(x))
            shape, dtype = aval.shape, aval.dtype
        if not _is_key(leaf):
            dtype = jax.dtypes.canonicalize_dtype(dtype)
        entry = {"path": jax.tree_util.keystr(p), "shape": list(shape)}
        expected.append(entry | {"dtype": str(dtype)})
    return expected, treedef


# --- reading ----------------------------------------------------------------


def _read_arrays(
    path: pathlib.Path, saved: list[dict[str, Any]], shardings: list[Any]
) -> tuple[list[Any], list[Any]]:
    """Each leaf's stored array and row digests (``None`` for an empty leaf).

    Host arrays where ``shardings[i]`` is ``None``, else global arrays of
    which this process holds its own rows.
    """
    state_dir = path / STATE
    if not state_dir.is_dir():
        raise CheckpointError(f"corrupt checkpoint {path}: {STATE}/ is missing")
    try:
        with _checkpointer() as ckptr:
            on_disk = ckptr.metadata(path).item_metadata[STATE]
            on_disk = dict(on_disk.tree if hasattr(on_disk, "tree") else on_disk)
            names = {
                f"{kind}_{i:05d}" for i in range(len(saved)) for kind in ("leaf", "sha")
            }
            if not set(on_disk) <= names:
                raise CheckpointError(
                    f"corrupt checkpoint {path}: {STATE}/ holds arrays the "
                    "manifest does not list"
                )
            # An explicit target: a checkpoint written by several processes
            # is otherwise refused by orbax ("topology mismatch"). What is on
            # disk is what is read, so the checks below compare it with the
            # manifest.
            targets = {}
            for name, meta in on_disk.items():
                s = shardings[int(name.rsplit("_", 1)[1])]
                targets[name] = (
                    np.empty(meta.shape, meta.dtype)
                    if s is None
                    else jax.ShapeDtypeStruct(meta.shape, meta.dtype, sharding=s)
                )
            found = ckptr.restore(
                path,
                args=ocp.args.Composite(**{STATE: ocp.args.StandardRestore(targets)}),
            )[STATE]
    except CheckpointError:
        raise
    except Exception as e:  # orbax/tensorstore raise many types
        raise CheckpointError(
            f"corrupt checkpoint {path}: orbax could not read the arrays: "
            f"{type(e).__name__}: {e}"
        ) from e
    arrays, digests = [], []
    for i, e in enumerate(saved):
        arr, sha = found.get(f"leaf_{i:05d}"), found.get(f"sha_{i:05d}")
        want = e["stored_shape"]
        if arr is None and int(np.prod(want, dtype=np.int64)) == 0:
            arr = np.zeros(want, e["stored_dtype"])
        elif arr is None or (sha is None and arr.size):
            raise CheckpointError(
                f"corrupt checkpoint {path}: leaf {i} {e['path']} is missing "
                f"from {STATE}/"
            )
        if shardings[i] is None:
            arr = np.asarray(arr)
            sha = None if sha is None else np.asarray(sha)
        if [list(arr.shape), str(arr.dtype)] != [want, e["stored_dtype"]]:
            raise CheckpointError(
                f"corrupt checkpoint {path}: leaf {i} {e['path']} was read as "
                f"{arr.dtype}{list(arr.shape)}, the manifest says "
                f"{e['stored_dtype']}{want}"
            )
        arrays.append(arr)
        digests.append(sha)
    return arrays, digests


def _first_altered_row(arr: Any, sha: Any) -> int | None:
    """The first row whose bytes differ from its digest (-1: the 0-d leaf).

    A host array is checked whole; a global array only in the rows this
    process holds (of each, the first replica).
    """
    if sha is None:  # an empty leaf
        return None
    if isinstance(arr, np.ndarray):
        blocks = [(0, arr, np.asarray(sha))]
    else:
        digest_of = {
            shard.index[0].indices(sha.shape[0])[:2]: np.asarray(shard.data)
            for shard in sha.addressable_shards
        }
        blocks = []
        for shard in arr.addressable_shards:
            if shard.replica_id == 0:
                start, stop, _ = shard.index[0].indices(arr.shape[0])
                blocks.append((start, np.asarray(shard.data), digest_of[(start, stop)]))
    for start, block, digests in blocks:
        got = _row_digests(block)
        if got.shape != digests.shape:
            return start if block.ndim else -1
        if block.ndim == 0:
            return None if np.array_equal(got, digests) else -1
        bad = np.flatnonzero((got != digests).any(axis=1))
        if bad.size:
            return start + int(bad[0])
    return None


def _place(arr: np.ndarray, sharding: Any) -> jax.Array:
    """A host array as a ``jax.Array`` laid out by ``sharding`` (or default)."""
    if sharding is None:
        return jax.device_put(arr)
    if jax.process_count() == 1:
        return jax.device_put(arr, sharding)
    return jax.make_array_from_callback(arr.shape, sharding, lambda i: arr[i])


# --- checks -----------------------------------------------------------------


def _check_config(path: pathlib.Path, manifest: Mapping[str, Any], config: Any):
    description = fingerprint.describe_config(config)
    wanted = fingerprint.fingerprint_of_description(description)
    found = manifest.get("config_fingerprint")
    if found == wanted:
        return
    diffs = fingerprint.config_differences(manifest.get("config"), description)
    raise CheckpointError(
        f"checkpoint {path} was written by a different configuration "
        f"(fingerprint {str(found)[:12]}, this run {wanted[:12]}); differing "
        f"fields: {'; '.join(diffs) or 'none recorded'}"
    )


def _check_structure(
    path: pathlib.Path, saved: list[dict[str, Any]], expected: list[dict[str, Any]]
):
    keys = ("path", "shape", "dtype")
    for i, (s, e) in enumerate(zip(saved, expected, strict=False)):
        if any(s[k] != e[k] for k in keys):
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
