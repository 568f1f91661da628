"""Step-size estimation: the fixed-point method, pure and as an Optax transform."""

from acerjax.optim.fixed_point import (
    FixedPointHyperParams,
    FixedPointState,
    check_hyperparams,
    fixed_point,
    fixed_point_init,
    fixed_point_params,
    fixed_point_step,
)

__all__ = [
    "FixedPointHyperParams",
    "FixedPointState",
    "check_hyperparams",
    "fixed_point",
    "fixed_point_init",
    "fixed_point_params",
    "fixed_point_step",
]
