"""Step-size estimation: the fixed-point method, pure and as an Optax transform,
and the helpers that give it both gradients (plain pytrees, flax nnx)."""

from acerjax.optim.anchor import (
    anchor_params,
    chain_at_anchor,
    fixed_point_states,
    value_and_grads_at_anchor,
)
from acerjax.optim.fixed_point import (
    FixedPointHyperParams,
    FixedPointState,
    check_hyperparams,
    fixed_point,
    fixed_point_init,
    fixed_point_params,
    fixed_point_step,
)
from acerjax.optim.nnx_anchor import nnx_value_and_grads_at_anchor

__all__ = [
    "FixedPointHyperParams",
    "FixedPointState",
    "anchor_params",
    "chain_at_anchor",
    "check_hyperparams",
    "fixed_point",
    "fixed_point_init",
    "fixed_point_params",
    "fixed_point_states",
    "fixed_point_step",
    "nnx_value_and_grads_at_anchor",
    "value_and_grads_at_anchor",
]
