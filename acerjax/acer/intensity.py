"""Replay intensity ν(t): how many replay steps follow environment step t.

The paper's eq. (18) is missing from our copy; ``docs/algorithm.md`` §2
reconstructs it as a linear ramp, ν(t) = ⌊comp_steps · min(1, t / min_capacity)⌋,
with t the number of tuples collected. The learner runs a *fixed-length* scan of
``comp_steps`` replay steps after every environment step and masks step j by
``j < ν(t)``: all learners of a vmapped batch then step in lock-step, and a
masked step leaves the state bit-identical. ``AcerConfig.intensity`` takes
any static, hashable callable mapping ``(t, comp_steps)`` to an int32 in
``[0, comp_steps]``; ``LinearRamp(min_capacity=1)`` replays ``comp_steps``
times as soon as the database holds a tuple.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from jax.typing import ArrayLike


@dataclasses.dataclass(frozen=True)
class LinearRamp:
    """ν(t) = ⌊comp_steps · min(1, t / min_capacity)⌋ (docs/algorithm.md §2).

    Math:
      ν(t) = ⌊comp_steps · min(t, min_capacity) / min_capacity⌋, computed in
      integers (exact).

    Attributes:
      min_capacity: tuples needed before the full ``comp_steps`` replays.

    Example:
      >>> int(LinearRamp(min_capacity=1000)(500, comp_steps=100))
      50

    References:
      Wawrzyński & Tanwani (2013), Section 5, eq. (18) [reconstructed,
      docs/algorithm.md §2].
    """

    min_capacity: int

    def __post_init__(self):
        if isinstance(self.min_capacity, bool) or not isinstance(
            self.min_capacity, int
        ):
            raise ValueError(f"min_capacity must be an int, got {self.min_capacity!r}")
        if self.min_capacity < 1:
            raise ValueError(f"min_capacity must be >= 1, got {self.min_capacity}")

    def __call__(self, t: ArrayLike, comp_steps: int) -> jax.Array:
        """Replay steps after environment step t (int32 in ``[0, comp_steps]``)."""
        t = jnp.minimum(jnp.asarray(t, jnp.int32), self.min_capacity)
        # int32 is exact here: comp_steps * min_capacity stays far below 2^31
        # for every sensible setting (10^2 * 10^5 in the paper).
        return (comp_steps * t) // self.min_capacity
