"""Fault isolation: detect non-finite learners and freeze them.

Every learner of a vmapped batch computes independently, so a learner whose
numbers blow up cannot disturb the others' arithmetic; what it must not do is
keep running on NaNs (wasting nothing but producing garbage metrics) or write
garbage into its database. After every environment step the learner checks
its new parameters, fixed-point states, environment state and tuple; if any is
non-finite, the step is discarded, the learner is flagged and its carry stops
changing from then on.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
from flax import struct
from jax.typing import ArrayLike


@struct.dataclass
class FaultState:
    """Per-learner fault flag.

    Attributes:
      flag: bool ``[]``, the learner produced a non-finite value and is frozen.
      step: int32 ``[]``, environment step at which it was detected (−1: never).
    """

    flag: jax.Array
    step: jax.Array


def fault_init() -> FaultState:
    """No fault yet."""
    return FaultState(flag=jnp.bool_(False), step=jnp.int32(-1))


def _float_leaves(tree: Any) -> list[jax.Array]:
    return [
        x
        for x in jax.tree.leaves(tree)
        if jnp.issubdtype(jnp.asarray(x).dtype, jnp.inexact)
    ]


def all_finite(tree: Any) -> jax.Array:
    """True iff every floating leaf of ``tree`` is finite (no NaN, no ±inf).

    Math:
      x · 0 = 0 for finite x and NaN for ±inf/NaN, so Σ_leaves Σ (x · 0) is
      finite iff every entry is; one fused reduction per leaf, no overflow.
      Integer and boolean leaves are ignored.

    Example:
      >>> bool(all_finite({"a": jnp.ones(3), "b": jnp.array([1.0, jnp.inf])}))
      False
    """
    total = jnp.float32(0.0)
    for x in _float_leaves(tree):
        total = total + jnp.sum(x * 0).astype(jnp.float32)
    return jnp.isfinite(total)


def no_nan(tree: Any) -> jax.Array:
    """True iff no floating leaf of ``tree`` holds a NaN (±inf allowed).

    The fixed-point state legitimately holds +inf (the previous period length
    n′ before the first period ends), so only NaN marks it as broken.

    Example:
      >>> bool(no_nan({"n": jnp.inf}))
      True
    """
    ok = jnp.bool_(True)
    for x in _float_leaves(tree):
        ok = ok & ~jnp.any(jnp.isnan(x))
    return ok


def update_faults(fault: FaultState, ok: ArrayLike, step: ArrayLike) -> FaultState:
    """Raise the flag (once) when ``ok`` is False; remember the first step."""
    new = ~jnp.asarray(ok, bool) & ~fault.flag
    return FaultState(
        flag=fault.flag | new,
        step=jnp.where(new, jnp.asarray(step, jnp.int32), fault.step),
    )
