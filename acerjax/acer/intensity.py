"""Replay-intensity schedules ν(t): how many replay steps follow environment step t.

The paper's eq. (18) is missing from our copy; ``docs/algorithm.md`` §2
reconstructs it as a linear ramp, ν(t) = ⌊comp_steps · min(1, t / min_capacity)⌋,
with t the number of tuples collected. The learner runs a *fixed-length* scan of
``comp_steps`` replay steps after every environment step and masks step j by
``j < ν(t)``: all learners of a vmapped batch then step in lock-step, and a
masked step leaves the state bit-identical. A schedule is therefore any
static, hashable object mapping ``(t, comp_steps)`` to an int32 in
``[0, comp_steps]``.
"""

from __future__ import annotations

import abc
import dataclasses

import jax
import jax.numpy as jnp
from jax.typing import ArrayLike


class IntensitySchedule(abc.ABC):
    """A replay-intensity schedule ν(t) (static: part of :class:`AcerConfig`)."""

    @abc.abstractmethod
    def __call__(self, t: ArrayLike, comp_steps: int) -> jax.Array:
        """Replay steps after environment step t.

        Args:
          t: tuples collected so far (int32 scalar).
          comp_steps: the static upper bound.

        Returns:
          int32 scalar in ``[0, comp_steps]``.
        """


@dataclasses.dataclass(frozen=True)
class LinearRamp(IntensitySchedule):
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
        t = jnp.minimum(jnp.asarray(t, jnp.int32), self.min_capacity)
        # int32 is exact here: comp_steps * min_capacity stays far below 2^31
        # for every sensible setting (10^2 * 10^5 in the paper).
        return (comp_steps * t) // self.min_capacity


@dataclasses.dataclass(frozen=True)
class ConstantIntensity(IntensitySchedule):
    """ν(t) = comp_steps once the database holds a tuple (ν(0) = 0).

    Example:
      >>> int(ConstantIntensity()(3, comp_steps=7))
      7
    """

    def __call__(self, t: ArrayLike, comp_steps: int) -> jax.Array:
        t = jnp.asarray(t, jnp.int32)
        return jnp.where(t > 0, jnp.int32(comp_steps), jnp.int32(0))
