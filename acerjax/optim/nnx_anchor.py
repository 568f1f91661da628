"""Both gradients of the fixed-point method for a flax ``nnx`` model."""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import jax

from acerjax.optim.anchor import anchor_params, value_and_grad_pair

if TYPE_CHECKING:
    from flax import nnx


def nnx_value_and_grads_at_anchor(
    loss_fn: Callable[..., Any],
    model: nnx.Module,
    optimizer: nnx.Optimizer,
    *batch: Any,
    has_aux: bool = False,
    vmap: bool = False,
) -> tuple[Any, nnx.State, nnx.State]:
    r"""``loss_fn(model, *batch)``, its gradient at θ and at the anchor θ*.

    The ``nnx`` form of :func:`~acerjax.optim.value_and_grads_at_anchor`:
    θ are the ``optimizer.wrt`` variables of ``model``, θ* is found in
    ``optimizer.opt_state`` (a ``fixed_point`` transform alone or inside
    ``optax.chain`` / ``inject_hyperparams`` / ``multi_transform``). Both points
    see the same ``batch`` and the same values of the other variables (the
    same dropout keys, hence the same sample ξ); the changes ``loss_fn`` makes
    to them at θ (batch statistics, RNG counts) are written back to ``model``,
    as ``nnx.value_and_grad`` does.

    Args:
      loss_fn: ``loss_fn(model, *batch) -> scalar`` (or ``(scalar, aux)``).
      model: the ``nnx.Module`` being trained.
      optimizer: its ``nnx.Optimizer``.
      *batch: the sample ξ.
      has_aux: as in ``jax.value_and_grad``.
      vmap: evaluate both points in one vmapped call (see
        :func:`~acerjax.optim.value_and_grads_at_anchor`).

    Returns:
      ``(value, grads, grads_at_anchor)``: the loss at θ, and g(θ, ξ),
      g(θ*, ξ) as ``nnx.State`` like those of ``nnx.grad``, ready for
      ``optimizer.update(model, grads, grads_at_anchor=grads_at_anchor)``.

    Example:
      >>> import jax.numpy as jnp, optax
      >>> from flax import nnx
      >>> from acerjax.optim import fixed_point, nnx_value_and_grads_at_anchor
      >>> model = nnx.Linear(2, 1, rngs=nnx.Rngs(0))
      >>> optimizer = nnx.Optimizer(model, fixed_point(), wrt=nnx.Param)
      >>> loss = lambda m, x, y: jnp.mean((m(x) - y) ** 2)
      >>> x, y = jnp.ones((4, 2)), jnp.zeros((4, 1))
      >>> value, g, g_anchor = nnx_value_and_grads_at_anchor(
      ...     loss, model, optimizer, x, y)
      >>> _ = optimizer.update(model, g, grads_at_anchor=g_anchor)
      >>> print(int(optimizer.opt_state.count[...]))
      1
    """
    from flax import nnx  # here: importing flax.nnx takes ~2 s, few users need it

    graphdef, params, rest = nnx.split(model, optimizer.wrt, ..., graph=optimizer.graph)
    pure_params = nnx.as_pure(params)
    anchor = anchor_params(nnx.as_pure(optimizer.opt_state), pure_params)

    def pure_loss(theta, rest):
        m = nnx.merge(graphdef, theta, rest, copy=True)
        out = loss_fn(m, *batch)
        _, _, new_rest = nnx.split(m, optimizer.wrt, ..., graph=optimizer.graph)
        loss, aux = out if has_aux else (out, None)
        return loss, (aux, nnx.as_pure(new_rest))

    (loss, (aux, new_rest)), grads, grads_at_anchor = value_and_grad_pair(
        pure_loss, pure_params, anchor, rest, has_aux=True, vmap=vmap
    )
    nnx.update(model, new_rest)  # the side effects of the evaluation at θ

    def as_variables(pure):  # the Param wrappers of nnx.grad's result
        return jax.tree.map(
            lambda v, x: v.replace(x), params, pure, is_leaf=_is_variable
        )

    value = (loss, aux) if has_aux else loss
    return value, as_variables(grads), as_variables(grads_at_anchor)


def _is_variable(x: Any) -> bool:
    from flax import nnx

    return isinstance(x, nnx.Variable)
