"""Whole-pytree helpers of the fixed-point method: reductions, descriptions.

The reduction accumulates in at least float32 (bf16 leaves are upcast) and
returns a float32 scalar, so the statistics of the step-size method have a fixed
dtype whatever the parameters' dtype.
"""

from __future__ import annotations

import functools
import operator
from typing import Any

import jax
import jax.numpy as jnp
import optax

STAT_DTYPE = jnp.float32
TINY = float(jnp.finfo(STAT_DTYPE).tiny)
"""The smallest normal float32: the floor of the method's divisors."""


def acc_dtype(dtype: jax.typing.DTypeLike) -> jnp.dtype:
    """The dtype gradient sums of a leaf of ``dtype`` are kept in (≥ float32)."""
    return jnp.promote_types(dtype, jnp.float32)


def tree_sums(fn, *trees: Any) -> jax.Array:
    """``[Σ_leaves Σ_i p_k[i] for p_k in fn(*leaves)]`` as a float32 ``[k]`` array.

    ``fn`` maps corresponding leaves (upcast to ≥ float32) to a tuple of ``k``
    element-wise products. Each product is reduced on its own (XLA merges sibling
    reductions that share inputs; stacking them first would materialise a
    ``[k, ...]`` copy on CPU), then the per-leaf results are added.
    """

    def leaf(*xs):
        dt = functools.reduce(jnp.promote_types, [acc_dtype(x.dtype) for x in xs])
        products = fn(*(x.astype(dt) for x in xs))
        return jnp.stack([jnp.sum(q).astype(STAT_DTYPE) for q in products])

    return functools.reduce(operator.add, jax.tree.leaves(jax.tree.map(leaf, *trees)))


def is_masked(x: Any) -> bool:
    """A ``MaskedNode``: where ``optax.masked``/``multi_transform`` left out a
    subtree that another transform owns."""
    return isinstance(x, optax.MaskedNode)


def describe(tree: Any) -> str:
    """The structure of ``tree`` with each leaf's shape, for error messages."""
    shapes = jax.tree.map(
        lambda x: "MaskedNode" if is_masked(x) else jnp.shape(x),
        tree,
        is_leaf=is_masked,
    )
    return str(shapes)


def select(pred: jax.Array, on_true: Any, on_false: Any) -> jax.Array:
    """``jnp.where`` for a scalar predicate as one ``select`` primitive (jnp.where
    adds a nested jit per call, which only slows compilation)."""
    dtype = jnp.result_type(on_true, on_false)  # Python scalars stay weak
    on_true, on_false = jnp.broadcast_arrays(
        jnp.asarray(on_true, dtype), jnp.asarray(on_false, dtype)
    )
    return jax.lax.select(jnp.broadcast_to(pred, on_false.shape), on_true, on_false)
