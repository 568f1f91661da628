"""Save and restore one pytree checkpoint, verified bit for bit.

A committed checkpoint is a directory ``path`` holding

* ``state/``: the pytree's leaves as a flat dict, written by orbax
  (``StandardCheckpointHandler``); typed PRNG keys are stored as their key data;
* ``manifest.json``: per leaf its key path, shape, dtype, PRNG implementation
  and the sha256 of its bytes, plus the run's configuration and fingerprint.

Both are written into a hidden staging directory next to ``path``
(``.<name>.partial-<pid>-<tag>``), fsynced, and only then renamed to ``path``.
So a directory named ``path`` is complete, and a save cut short (a kill, a full
disk) leaves only a staging directory, which is never read as a checkpoint.

Restore re-checks everything the manifest promises: a missing manifest
(partial), unreadable or altered arrays (corrupt), a different configuration or
a different pytree structure are refused with a :class:`CheckpointError` whose
message says which.

The tree structure itself (dataclass and NamedTuple types, static fields) comes
from the template passed to :func:`restore_checkpoint` (e.g. ``jax.eval_shape``
of the init function): it cannot be rebuilt from files, and static fields are
configuration, which the fingerprint covers. Weak types are not stored: restored
arrays are strongly typed (the runner strips weak types before it saves).
"""

from __future__ import annotations

import hashlib
import json
import os
import pathlib
import shutil
import uuid
from collections.abc import Mapping
from typing import Any, TypeVar

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp

from acerjax.experiment import fingerprint

FORMAT = "acerjax-checkpoint-v1"
MANIFEST = "manifest.json"
STATE = "state"
STAGING_MARK = ".partial-"

PyTree = TypeVar("PyTree")


class CheckpointError(RuntimeError):
    """A checkpoint is missing, partial, corrupt or from a different run."""


def save_checkpoint(
    path: str | os.PathLike,
    state: Any,
    *,
    config: Any,
    metadata: Mapping[str, Any] | None = None,
) -> pathlib.Path:
    """Writes ``state`` to a new checkpoint directory ``path``, atomically.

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
    description = fingerprint.describe_config(config)
    leaves, arrays = _encode(state)
    manifest = {
        "format": FORMAT,
        "config_fingerprint": fingerprint.fingerprint_of_description(description),
        "config": description,
        "metadata": dict(metadata or {}),
        "leaves": leaves,
    }
    final.parent.mkdir(parents=True, exist_ok=True)
    tag = f"{os.getpid()}-{uuid.uuid4().hex[:8]}"
    staging = final.with_name(f".{final.name}{STAGING_MARK}{tag}")
    staging.mkdir()
    try:
        _write_arrays(staging / STATE, arrays)
        _write_manifest(staging, manifest)
        _fsync_tree(staging)
        # The commit point: after this rename the checkpoint exists, complete.
        os.rename(staging, final)
        _fsync_dir(final.parent)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    return final


def read_manifest(path: str | os.PathLike) -> dict[str, Any]:
    """Reads and sanity-checks a checkpoint's manifest.

    Args:
      path: a checkpoint directory written by :func:`save_checkpoint`.

    Returns:
      The manifest dict: ``format``, ``config_fingerprint``, ``config``,
      ``metadata`` and ``leaves``.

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
    manifest_path = path / MANIFEST
    if not manifest_path.is_file():
        raise CheckpointError(
            f"partial checkpoint {path}: {MANIFEST} is missing (the save was "
            "interrupted before it was committed); refusing to restore it"
        )
    try:
        manifest = json.loads(manifest_path.read_text())
    except (OSError, ValueError) as e:
        raise CheckpointError(f"corrupt checkpoint {path}: bad {MANIFEST}: {e}") from e
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT:
        raise CheckpointError(
            f"corrupt checkpoint {path}: {MANIFEST} is not a {FORMAT} manifest"
        )
    return manifest


def restore_checkpoint(path: str | os.PathLike, like: PyTree, *, config: Any) -> PyTree:
    """Restores a checkpoint into the structure of ``like``, verifying it.

    Args:
      path: a checkpoint directory written by :func:`save_checkpoint`.
      like: a template with the saved pytree's structure: the pytree itself,
        or ``jax.eval_shape`` of the function that builds it. Only structure,
        shapes and dtypes are read.
      config: the current run's configuration; it must have the fingerprint
        stored in the checkpoint.

    Returns:
      A pytree with ``like``'s structure whose leaves are ``jax.Array`` s
      (typed PRNG keys as typed keys of their saved implementation), equal bit
      for bit to the saved ones.

    Raises:
      CheckpointError: the checkpoint is missing, partial, corrupt (a leaf's
        bytes differ from their checksum, an array file is unreadable), from a
        different configuration, or of a different structure than ``like``.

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

    arrays = _read_arrays(path, saved)
    leaves = []
    for i, (entry, arr) in enumerate(zip(saved, arrays, strict=True)):
        if _sha256(arr) != entry["sha256"]:
            raise CheckpointError(
                f"corrupt checkpoint {path}: leaf {i} {entry['path']} does not "
                "match its sha256 checksum (the array data was altered)"
            )
        leaves.append(arr)
    leaves = jax.device_put(leaves)
    for i, entry in enumerate(saved):
        if entry["key_impl"] is not None:
            leaves[i] = jax.random.wrap_key_data(leaves[i], impl=entry["key_impl"])
        shape, dtype = list(leaves[i].shape), str(leaves[i].dtype)
        if (shape, dtype) != (entry["shape"], entry["dtype"]):
            raise CheckpointError(
                f"corrupt checkpoint {path}: leaf {i} {entry['path']} decodes to "
                f"{dtype}{shape}, the manifest says {entry['dtype']}{entry['shape']}"
            )
    return jax.tree_util.tree_unflatten(treedef, leaves)


# --- encoding ---------------------------------------------------------------


def _is_key(x: Any) -> bool:
    dtype = getattr(x, "dtype", None)
    return dtype is not None and jax.dtypes.issubdtype(dtype, jax.dtypes.prng_key)


def _leaf_name(i: int) -> str:
    # A fixed-width name per leaf keeps orbax's flat dict independent of the
    # key-path spelling (which may hold characters orbax treats specially).
    return f"leaf_{i:05d}"


def _encode(state: Any) -> tuple[list[dict[str, Any]], dict[str, np.ndarray]]:
    """Flattens ``state`` into manifest entries and host arrays to save."""
    flat = jax.tree_util.tree_flatten_with_path(state)[0]
    paths = [jax.tree_util.keystr(p) for p, _ in flat]
    values, impls = [], []
    for _, leaf in flat:
        if _is_key(leaf):
            impls.append(str(jax.random.key_impl(leaf)))
            values.append(jax.random.key_data(leaf))
        else:
            impls.append(None)
            if not isinstance(leaf, jax.Array):
                # Store what the leaf becomes as a jax.Array (Python scalars get
                # JAX's default dtypes, float64 is float32 unless x64 is on), so
                # the restored leaf has the dtype a template built by JAX has.
                arr = np.asarray(leaf)
                leaf = arr.astype(jax.dtypes.canonicalize_dtype(arr.dtype))
            values.append(leaf)
    # One device_get for the whole tree: a single host sync, not one per leaf.
    # order="C", not np.ascontiguousarray: that one turns 0-d arrays into 1-d.
    host = [np.asarray(v, order="C") for v in jax.device_get(values)]
    leaves, arrays = [], {}
    for i, ((_, leaf), arr) in enumerate(zip(flat, host, strict=True)):
        leaves.append(
            {
                "path": paths[i],
                "shape": list(np.shape(leaf)),
                "dtype": str(leaf.dtype) if impls[i] else str(arr.dtype),
                "key_impl": impls[i],
                "stored_shape": list(arr.shape),
                "stored_dtype": str(arr.dtype),
                "sha256": _sha256(arr),
            }
        )
        # orbax refuses zero-size arrays; their shape and dtype say it all.
        if arr.size:
            arrays[_leaf_name(i)] = arr
    return leaves, arrays


def _sha256(arr: np.ndarray) -> str:
    raw = np.asarray(arr, order="C").reshape(-1).view(np.uint8)
    return hashlib.sha256(memoryview(raw)).hexdigest()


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


# --- checks -----------------------------------------------------------------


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


# --- files ------------------------------------------------------------------


def _write_arrays(directory: pathlib.Path, arrays: Mapping[str, np.ndarray]):
    with ocp.Checkpointer(ocp.StandardCheckpointHandler()) as ckptr:
        ckptr.save(directory, args=ocp.args.StandardSave(dict(arrays)))


def _read_arrays(path: pathlib.Path, saved: list[dict[str, Any]]) -> list[np.ndarray]:
    stored = {
        _leaf_name(i)
        for i, e in enumerate(saved)
        if int(np.prod(e["stored_shape"], dtype=np.int64))
    }
    if stored:
        state_dir = path / STATE
        if not state_dir.is_dir():
            raise CheckpointError(f"corrupt checkpoint {path}: {STATE}/ is missing")
        try:
            with ocp.Checkpointer(ocp.StandardCheckpointHandler()) as ckptr:
                found = ckptr.restore(state_dir, args=ocp.args.StandardRestore())
        except Exception as e:  # orbax/tensorstore raise many types
            raise CheckpointError(
                f"corrupt checkpoint {path}: orbax could not read the arrays: "
                f"{type(e).__name__}: {e}"
            ) from e
        if not isinstance(found, Mapping) or set(found) != stored:
            raise CheckpointError(
                f"corrupt checkpoint {path}: {STATE}/ does not hold the leaves "
                f"the manifest lists"
            )
    else:
        found = {}
    arrays = []
    for i, e in enumerate(saved):
        dtype, shape = jnp.dtype(e["stored_dtype"]), tuple(e["stored_shape"])
        arr = np.asarray(found[_leaf_name(i)]) if _leaf_name(i) in stored else None
        if arr is None:
            arr = np.zeros(shape, dtype)
        if arr.shape != shape or arr.dtype != dtype:
            raise CheckpointError(
                f"corrupt checkpoint {path}: leaf {i} {e['path']} was read as "
                f"{arr.dtype}{list(arr.shape)}, the manifest says "
                f"{dtype}{list(shape)}"
            )
        arrays.append(arr)
    return arrays


def _write_manifest(directory: pathlib.Path, manifest: Mapping[str, Any]):
    (directory / MANIFEST).write_text(json.dumps(manifest, indent=1))


def _fsync_tree(root: pathlib.Path):
    # Page cache survives a killed process, but not a power cut: make the data
    # durable before the rename makes the checkpoint visible.
    for dirpath, _, filenames in os.walk(root):
        for name in filenames:
            fd = os.open(os.path.join(dirpath, name), os.O_RDONLY)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)
        _fsync_dir(pathlib.Path(dirpath))


def _fsync_dir(directory: pathlib.Path):
    fd = os.open(directory, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
