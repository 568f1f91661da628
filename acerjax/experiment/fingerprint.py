"""Canonical descriptions and fingerprints of run configurations.

A checkpoint records the configuration of the run that wrote it, so that a
resumed run with a different configuration is refused instead of silently
continuing someone else's learner. The description is plain JSON (so it can sit
in the checkpoint manifest and a mismatch can name the differing fields); the
fingerprint is the sha256 of its canonical JSON text.
"""

from __future__ import annotations

import dataclasses
import enum
import hashlib
import json
import math
import types
from collections.abc import Mapping
from typing import Any

import jax
import numpy as np

Json = Any  # None | bool | int | float | str | list[Json] | dict[str, Json]

_MISSING = "<missing>"


def describe_config(config: Any) -> Json:
    """Turns a configuration into canonical, JSON-serialisable data.

    Dataclasses (``flax.struct`` ones included) and NamedTuples become dicts
    with a ``"__type__"`` entry (so two config classes with the same fields
    still differ); arrays become ``{"__array__": dtype, "shape": ..., "values":
    ...}``; classes and functions become their qualified names. Anything else
    (an object whose ``repr`` may hold a memory address) is refused, because a
    fingerprint must be the same in every process.

    Args:
      config: a frozen dataclass, NamedTuple, mapping, sequence, array, scalar,
        string or ``None``, nested arbitrarily.

    Returns:
      A tree of dicts, lists, strings, numbers, booleans and ``None``.

    Raises:
      TypeError: naming the path of a value that has no canonical description.

    Example:
      >>> import dataclasses
      >>> @dataclasses.dataclass(frozen=True)
      ... class Cfg:
      ...     gamma: float = 0.99
      ...     sizes: tuple[int, ...] = (64, 64)
      >>> describe_config(Cfg())["sizes"]
      [64, 64]
    """
    return _describe(config, "config")


def config_fingerprint(config: Any) -> str:
    """Returns the sha256 hex digest of a configuration's canonical description.

    Args:
      config: anything :func:`describe_config` accepts.

    Returns:
      A 64-character lowercase hex string, equal across processes and machines
      for equal configurations.

    Example:
      >>> config_fingerprint({"gamma": 0.99}) == config_fingerprint({"gamma": 0.99})
      True
      >>> config_fingerprint({"gamma": 0.99}) == config_fingerprint({"gamma": 0.9})
      False
    """
    return fingerprint_of_description(describe_config(config))


def fingerprint_of_description(description: Json) -> str:
    """Returns the sha256 hex digest of an already canonical description.

    Args:
      description: the output of :func:`describe_config`.

    Returns:
      A 64-character lowercase hex string.

    Example:
      >>> d = describe_config([1, 2])
      >>> fingerprint_of_description(d) == config_fingerprint([1, 2])
      True
    """
    text = json.dumps(description, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def config_differences(old: Json, new: Json, *, limit: int = 5) -> list[str]:
    """Lists the fields on which two configuration descriptions differ.

    Args:
      old: a description (e.g. the one stored in a checkpoint).
      new: another description (e.g. the current run's).
      limit: at most this many differences are listed; a last line counts the
        rest.

    Returns:
      Lines ``"path: old -> new"``, in sorted path order; empty when equal.

    Example:
      >>> config_differences({"lr": 0.1, "n": 2}, {"lr": 0.2, "n": 2})
      ['lr: 0.1 -> 0.2']
    """
    flat_old, flat_new = _flatten(old, ""), _flatten(new, "")
    lines = []
    for path in sorted(set(flat_old) | set(flat_new)):
        a, b = flat_old.get(path, _MISSING), flat_new.get(path, _MISSING)
        if a != b:
            lines.append(f"{path or '<root>'}: {a!r} -> {b!r}")
    if len(lines) > limit:
        lines = lines[:limit] + [f"... and {len(lines) - limit} more"]
    return lines


def _describe(x: Any, path: str) -> Json:
    if x is None or isinstance(x, bool | int | str):
        return x
    if isinstance(x, float):
        # JSON has no NaN/inf; strings keep the description strict JSON.
        return x if math.isfinite(x) else repr(x)
    if isinstance(x, enum.Enum):
        return f"{_qualname(type(x))}.{x.name}"
    if isinstance(x, type | types.FunctionType | types.BuiltinFunctionType):
        return _qualname(x)
    if isinstance(x, np.ndarray | np.generic | jax.Array):
        if jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key):
            x = jax.random.key_data(x)
        arr = np.asarray(x)
        return {
            "__array__": str(arr.dtype),
            "shape": list(arr.shape),
            "values": _describe(arr.tolist(), path),
        }
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        fields = {f.name: getattr(x, f.name) for f in dataclasses.fields(x)}
        return _describe_fields(type(x), fields, path)
    if isinstance(x, tuple) and hasattr(x, "_fields"):  # NamedTuple
        return _describe_fields(type(x), x._asdict(), path)
    if isinstance(x, Mapping):
        out = {}
        for k, v in x.items():
            if not isinstance(k, str | int):
                raise TypeError(f"describe_config: key {k!r} at {path} is not a str")
            out[str(k)] = _describe(v, f"{path}.{k}")
        return out
    if isinstance(x, list | tuple):
        return [_describe(v, f"{path}[{i}]") for i, v in enumerate(x)]
    raise TypeError(
        f"describe_config: {path} is a {type(x).__qualname__}, which has no "
        "canonical description (use dataclasses, tuples, dicts, arrays, scalars)"
    )


def _describe_fields(cls: type, fields: Mapping[str, Any], path: str) -> Json:
    out = {"__type__": _qualname(cls)}
    for name, value in fields.items():
        out[name] = _describe(value, f"{path}.{name}")
    return out


def _qualname(obj: Any) -> str:
    return f"{obj.__module__}.{obj.__qualname__}"


def _flatten(d: Json, prefix: str) -> dict[str, Json]:
    if isinstance(d, dict):
        out: dict[str, Json] = {}
        for k, v in d.items():
            out.update(_flatten(v, f"{prefix}.{k}" if prefix else str(k)))
        return out
    return {prefix: d}
