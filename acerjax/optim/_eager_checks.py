"""Warnings of ``fixed_point.update`` for misuses only visible in the values.

Both checks read concrete arrays, so they run when ``update`` is called
outside ``jit``/``vmap`` (a first eager try of a training loop, where such
mistakes are made) and are skipped while tracing: a traced check would need a
host callback on every step of a compiled run.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

# ‖a − b‖ ≤ rtol (‖a‖ + ‖b‖): gradients taken at the same point for the same
# sample are equal up to rounding (bitwise, unless evaluated in another order).
_GRAD_RTOL = 1e-4
# θ + (θ_next − θ) rounds in the parameters' dtype: a few ulps per element.
_ULPS = 64


def _concrete(*trees: Any) -> bool:
    return all(not isinstance(x, jax.core.Tracer) for x in jax.tree.leaves(trees))


def _norms(a: Any, b: Any) -> tuple[float, float, float] | None:
    """(‖a − b‖, ‖a‖, ‖b‖) over whole trees; None if their leaves differ."""
    xs, ys = jax.tree.leaves(a), jax.tree.leaves(b)
    if len(xs) != len(ys) or any(
        jnp.shape(x) != jnp.shape(y) for x, y in zip(xs, ys, strict=True)
    ):
        return None
    sq = lambda t: sum(float(np.sum(np.square(np.asarray(x, np.float64)))) for x in t)
    diff = sum(
        float(np.sum(np.square(np.asarray(x, np.float64) - np.asarray(y, np.float64))))
        for x, y in zip(xs, ys, strict=True)
    )
    return diff**0.5, sq(xs) ** 0.5, sq(ys) ** 0.5


def _rtol(tree: Any) -> float:
    eps = [float(jnp.finfo(x.dtype).eps) for x in jax.tree.leaves(tree)]
    return _ULPS * max(eps, default=0.0)


def warn_on_misuse(
    state: Any,
    updates: Any,
    grads_at_anchor: Any,
    params: Any,
    current: Callable[[], Any],
) -> None:
    """Warns when ``params`` is not the point the fixed point last returned, or
    when, at the start of a period (θ = θ*), g(θ, ξ) and g(θ*, ξ) differ.

    Args:
      state: the :class:`~acerjax.optim.FixedPointState` before the update.
      updates, grads_at_anchor: the two gradients handed to ``update``.
      params: the ``params`` handed to ``update``.
      current: returns ``fixed_point_params(state)``, the point θ* − βG (only
        called outside tracing).
    """
    if not _concrete(state, updates, grads_at_anchor, params):
        return
    moved = _norms(params, current())
    if moved is not None and moved[0] > _rtol(params) * (moved[1] + moved[2]):
        warnings.warn(
            "fixed_point.update: params differ from the point θ* − βG that the"
            " fixed point returned last; the updates move them back to that"
            " point, so a change made to params between updates is overwritten."
            " Change the anchor instead (a new fixed_point().init(params)), or"
            " see docs/api.md for constraints.",
            stacklevel=3,
        )
        return
    if int(state.count) != 0:
        return
    # A period starts at θ = θ*: both gradients are of the same point.
    gap = _norms(updates, grads_at_anchor)
    if gap is not None and gap[0] > _GRAD_RTOL * (gap[1] + gap[2]):
        warnings.warn(
            "fixed_point.update: at the start of an estimation period (θ = θ*)"
            " `updates` and `grads_at_anchor` differ, so they are not the"
            " gradients of one sample at one point. A transform before"
            " fixed_point changed only `updates` (optax.chain hands"
            " grads_at_anchor on unchanged: use acerjax.chain_at_anchor, which"
            " applies the earlier transforms to both), or the two gradients were"
            " computed for different samples (other minibatches or dropout"
            " keys). The instability test then halves β over and over.",
            stacklevel=3,
        )
