"""The fixed point's reconstructed options: their choices and formulas.

Lines 24–26 of Algorithm 3 are lost in our copy of the paper;
``docs/fixed_point.md`` §2 rebuilds them with a default and alternatives.
An option is given by name (its formula is chosen when the update is
traced) or by code, the name's index in :data:`OPTION_CHOICES` (a number
or an array: each learner of a batch then gets its own formula, selected
with the same bits as by name). :func:`period_end_scale` is used by
:func:`acerjax.optim.fixed_point_step` and by the fused replay kernel
(:mod:`acerjax.kernels.replay_math`).
"""

from __future__ import annotations

from typing import Any, Literal

import jax
import jax.numpy as jnp

from acerjax.optim._tree import STAT_DTYPE, TINY, select

Scaling = Literal["max", "decay", "current"]
HbarFloor = Literal["sq_norm", "scaled"]
Increment = Literal["rel", "exp"]

OPTION_CHOICES = {
    "scaling": ("max", "decay", "current"),
    "hbar_floor": ("sq_norm", "scaled"),
    "increment": ("rel", "exp"),
}
"""The reconstructed options and their choices; a choice's code is its index."""


def _choose(name: str, option: Any, branches: tuple) -> Any:
    """``branches[i]`` for the choice of index i of option ``name``.

    A name picks its branch now (only that formula is traced); a code, the
    choice's index (an array, maybe traced), picks it with selects: every
    branch is computed and the result is bitwise the picked branch's.
    """
    if isinstance(option, str):
        return branches[OPTION_CHOICES[name].index(option)]
    code = jnp.asarray(option)
    out = branches[-1]
    for i in range(len(branches) - 2, -1, -1):
        out = select(code == i, branches[i], out)
    return out


def period_end_scale(
    s_sq: jax.Array,
    delta: jax.Array,
    scale: jax.Array,
    alpha1: jax.Array,
    *,
    scaling: Any,
    hbar_floor: Any,
    increment: Any,
) -> tuple[jax.Array, jax.Array]:
    """Lines 24–26 [reconstructed]: the step-size factor and the new h̄.

    Args:
      s_sq: ‖G*‖² at the period's end.
      delta: Δ of eqs. 15–16.
      scale: h̄ so far (0 before the first period end).
      alpha1: α₁.
      scaling, hbar_floor, increment: the options, names or codes
        (:class:`FixedPointHyperParams`).

    Returns:
      ``(factor, new_scale)``: β is multiplied by ``factor`` at a period end
      and h̄ becomes ``new_scale``. Scalars only: the fused replay kernel
      (:mod:`acerjax.kernels.replay_math`) calls it too.
    """
    tiny = jnp.asarray(TINY, STAT_DTYPE)
    s_scaled = s_sq / (1.0 - alpha1)
    # Line 24: keep h̄ from being tiny (h̄ = 0 before any end).
    hbar = jnp.maximum(scale, _choose("hbar_floor", hbar_floor, (s_sq, s_scaled)))
    # Line 25: a relative increment scaled by h̄.
    ratio = delta / jnp.maximum(hbar, tiny)
    factor = _choose("increment", increment, (1.0 + ratio, jnp.exp(ratio)))
    # Line 26 (and its annealing variants).
    new_scale = _choose(
        "scaling",
        scaling,
        (jnp.maximum(hbar, s_scaled), jnp.maximum(alpha1 * hbar, s_scaled), s_scaled),
    )
    return factor, new_scale
