"""The paper's actors: softmax over μ/τ (discrete) and Gaussian N(μ, σ²I).

Both read the actor network's output μ(s; θ) (``[A]`` for one state) and
share the penalty l(s, θ) = c Σᵢ max{0, |μᵢ| − bound}² that keeps the network
outputs in range (for the softmax, |μᵢ| ≤ 20 bounds the ratio of the most to
the least probable action by e⁴ ≈ 54 at τ = 10).

A policy is a static object (it fixes shapes); its numeric parameters are
leaves of the learner's :class:`~acerjax.acer.AcerHParams` (``temperature``,
``sigma``, ``penalty_coef``, ``penalty_bound``; scalars, or ``[B]`` under
vmap), which the methods take as ``params``.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import jax
import jax.numpy as jnp
from jax.typing import ArrayLike

from acerjax.envs.base import ActionSpace, BoxActions, DiscreteActions


def bound_penalty(mu: ArrayLike, coef: ArrayLike, bound: ArrayLike) -> jax.Array:
    """The penalty l = c Σᵢ max{0, |μᵢ| − bound}².

    Args:
      mu: network outputs ``[..., A]``.
      coef: c.
      bound: the bound.

    Returns:
      ``[...]``, the penalty per state.

    Example:
      >>> float(bound_penalty(jnp.array([21.0, -23.0, 5.0]), 1.0, 20.0))
      10.0

    References:
      Wawrzyński & Tanwani (2013), Section 6.1.2 (octopus) and 6.2.2 (cheetah).
    """
    excess = jnp.maximum(0.0, jnp.abs(mu) - bound)
    return coef * jnp.sum(excess**2, axis=-1)


@dataclasses.dataclass(frozen=True)
class SoftmaxPolicy:
    """P(i | s) = exp(μᵢ/τ) / Σⱼ exp(μⱼ/τ) over ``num_actions`` actions (eq. 20).

    Actions are int32 scalars; ``env_action`` is the identity.
    """

    num_actions: int

    @property
    def output_size(self) -> int:
        """Outputs of the actor network."""
        return self.num_actions

    def log_prob(self, mu: ArrayLike, action: ArrayLike, params: Any):
        """ln π(a; s, θ) = μₐ/τ − logsumexp(μ/τ).

        Args:
          mu: ``[..., A]`` network outputs.
          action: ``[...]`` int actions (floats holding integers are accepted:
            the replay buffer stores actions as float32).
          params: policy parameters.

        Returns:
          ``[...]`` log-probabilities.
        """
        logits = jnp.asarray(mu) / params.temperature
        logp_all = jax.nn.log_softmax(logits, axis=-1)
        action = jnp.asarray(action).astype(jnp.int32)
        # A one-hot select and sum, not take_along_axis: the same value bit
        # for bit (one term, the rest exact zeros), but its gradient is an
        # elementwise select that fuses, where take_along_axis's is a
        # scatter-add into zeros (three GPU kernels per replay step).
        chosen = jnp.arange(logp_all.shape[-1]) == action[..., None]
        return jnp.sum(jnp.where(chosen, logp_all, 0.0), axis=-1)

    def sample(self, key: jax.Array, mu: ArrayLike, params: Any):
        """Draw a ~ π(·; s, θ); returns ``(action int32 [], log_prob [])``."""
        logits = jnp.asarray(mu) / params.temperature
        action = jax.random.categorical(key, logits).astype(jnp.int32)
        return action, self.log_prob(mu, action, params)

    def penalty(self, mu: ArrayLike, params: Any) -> jax.Array:
        """l(s, θ) = c Σᵢ max{0, |μᵢ| − bound}² (paper: c = 1, bound = 20)."""
        return bound_penalty(mu, params.penalty_coef, params.penalty_bound)

    def env_action(self, action: jax.Array) -> jax.Array:
        """The action handed to the environment."""
        return action

    def action_shape(self) -> tuple[int, ...]:
        """Shape of one action."""
        return ()


@dataclasses.dataclass(frozen=True)
class GaussianPolicy:
    """a ~ N(μ(s; θ), σ² I) over ``dim`` dimensions; the env gets clip(a, low, high).

    The replay database stores the sampled, *unclipped* action and its density,
    so ratios of densities stay exact; the environment sees the action
    projected on its range, as in the paper ("each component of the action is
    projected on the interval").
    """

    dim: int
    low: float
    high: float

    @property
    def output_size(self) -> int:
        """Outputs of the actor network."""
        return self.dim

    def log_prob(self, mu: ArrayLike, action: ArrayLike, params: Any):
        """ln N(a; μ, σ²I) = −Σ(a − μ)²/(2σ²) − A ln σ − (A/2) ln 2π.

        Args:
          mu: ``[..., A]`` means.
          action: ``[..., A]`` actions.
          params: policy parameters.

        Returns:
          ``[...]`` log-densities.
        """
        sigma = params.sigma
        z = (jnp.asarray(action) - jnp.asarray(mu)) / sigma
        return -0.5 * jnp.sum(z**2, axis=-1) - self.dim * (
            jnp.log(sigma) + 0.5 * math.log(2.0 * math.pi)
        )

    def sample(self, key: jax.Array, mu: ArrayLike, params: Any):
        """Draw a ~ N(μ, σ²I); returns ``(action [A], log_density [])``."""
        mu = jnp.asarray(mu)
        action = mu + params.sigma * jax.random.normal(key, mu.shape, mu.dtype)
        return action, self.log_prob(mu, action, params)

    def penalty(self, mu: ArrayLike, params: Any) -> jax.Array:
        """l(s, θ) = c Σᵢ max{0, |μᵢ| − bound}² (paper: c = 10⁻³, bound = 30)."""
        return bound_penalty(mu, params.penalty_coef, params.penalty_bound)

    def env_action(self, action: jax.Array) -> jax.Array:
        """The action projected on the environment's range."""
        return jnp.clip(action, self.low, self.high)

    def action_shape(self) -> tuple[int, ...]:
        """Shape of one action."""
        return (self.dim,)


Policy = SoftmaxPolicy | GaussianPolicy


def make_policy(action_space: ActionSpace) -> Policy:
    """The paper's actor for an action space: softmax if discrete, else Gaussian.

    Example:
      >>> make_policy(DiscreteActions(6))
      SoftmaxPolicy(num_actions=6)

    References:
      Wawrzyński & Tanwani (2013), eq. (20) and Section 6.2.2.
    """
    if isinstance(action_space, DiscreteActions):
        return SoftmaxPolicy(num_actions=action_space.n)
    if isinstance(action_space, BoxActions):
        return GaussianPolicy(
            dim=action_space.dim,
            low=float(action_space.low),
            high=float(action_space.high),
        )
    raise ValueError(f"action_space unsupported: {action_space!r}")
