"""Canonical descriptions and fingerprints of run configurations.

A checkpoint records the configuration that wrote it, so that a resumed run
with another one is refused instead of continuing someone else's learner. The
description is plain JSON (a mismatch can name the differing fields); the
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

    Dataclasses (``flax.struct`` ones too) and NamedTuples become dicts with
    a ``"__type__"`` entry (two classes with the same fields differ); arrays
    ``{"__array__": dtype, "shape": ..., "values": ...}``; classes, functions
    and enums their qualified names. Anything else (whose ``repr`` may hold a
    memory address) is refused: a fingerprint must be equal in every process.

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
    """The sha256 hex digest of :func:`describe_config`'s canonical JSON text.

    Example:
      >>> config_fingerprint({"gamma": 0.99}) == config_fingerprint({"gamma": 0.99})
      True
      >>> config_fingerprint({"gamma": 0.99}) == config_fingerprint({"gamma": 0.9})
      False
    """
    text = json.dumps(describe_config(config), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def config_differences(old: Json, new: Json, *, limit: int = 5) -> list[str]:
    """Lists the fields on which two configuration descriptions differ.

    Returns:
      Lines ``"path: old -> new"`` in path order, at most ``limit`` and a line
      counting the rest; empty when equal.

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
        return _describe({"__type__": _qualname(type(x))} | fields, path)
    if isinstance(x, tuple) and hasattr(x, "_fields"):  # NamedTuple
        return _describe({"__type__": _qualname(type(x))} | x._asdict(), path)
    if isinstance(x, Mapping):
        if not all(isinstance(k, str | int) for k in x):
            raise TypeError(f"describe_config: a key at {path} is not a str")
        return {str(k): _describe(v, f"{path}.{k}") for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_describe(v, f"{path}[{i}]") for i, v in enumerate(x)]
    raise TypeError(
        f"describe_config: {path} is a {type(x).__qualname__}, which has no "
        "canonical description (use dataclasses, tuples, dicts, arrays, scalars)"
    )


def _qualname(obj: Any) -> str:
    return f"{obj.__module__}.{obj.__qualname__}"


def _flatten(d: Json, prefix: str) -> dict[str, Json]:
    if isinstance(d, dict):
        out: dict[str, Json] = {}
        for k, v in d.items():
            out.update(_flatten(v, f"{prefix}.{k}" if prefix else str(k)))
        return out
    return {prefix: d}
