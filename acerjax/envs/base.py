"""The environment contract every acerjax environment satisfies (gymnax-style).

An environment is a stateless object holding only *static* structure (sizes,
index tables). Everything that may vary between learners under ``vmap`` —
physical constants, goal ranges, time limits — lives in an ``EnvParams``
pytree, and everything that changes during an episode in an ``EnvState``
pytree. Both are ``flax.struct.dataclass`` so a sweep can ``vmap`` over them.

    obs, state = env.reset(key, params)
    obs, state, reward, terminated, truncated, info = env.step(
        key, state, action, params)

``terminated``: the new state is terminal (the value of the next state is 0).
``truncated``: the episode was cut (time limit); the next state is not terminal
and its value must be bootstrapped. ``info`` is a dict with a fixed set of keys
and fixed shapes for a given environment (so ``lax.scan`` can carry it); every
environment provides ``info["success"]`` (bool, shape ``()``).

Auto-reset is not done inside ``step``: it is a wrapper used by the learner
(``acerjax.envs.wrappers``), so a plain ``step`` stays a pure transition.
Under ``vmap`` that wrapper computes a reset on *every* step (a select, not a
branch), so an environment whose reset does heavy work that depends on
``params`` only (the octopus arm simulates its start poses) can hand that work
to :meth:`Environment.reset_cache` once per episode stream and reset cheaply
with :meth:`Environment.reset_with_cache`.
"""

from __future__ import annotations

import abc
import dataclasses
from typing import Any, Generic, TypeVar

import jax

TEnvState = TypeVar("TEnvState")
TEnvParams = TypeVar("TEnvParams")


@dataclasses.dataclass(frozen=True)
class DiscreteActions:
    """A discrete action space with ``n`` actions (actions are int32 scalars)."""

    n: int


@dataclasses.dataclass(frozen=True)
class BoxActions:
    """A continuous action space: float vectors of shape ``(dim,)`` in [low, high].

    ``low``/``high`` document the range the environment accepts; the policy, not
    the environment, decides how to respect it (the paper's Gaussian actor
    penalises means outside the range).
    """

    dim: int
    low: float
    high: float


ActionSpace = DiscreteActions | BoxActions


class Environment(abc.ABC, Generic[TEnvState, TEnvParams]):
    """Abstract gymnax-style environment. Subclasses implement four members."""

    @property
    @abc.abstractmethod
    def default_params(self) -> TEnvParams:
        """The paper's configuration as an ``EnvParams`` pytree."""

    @property
    @abc.abstractmethod
    def observation_size(self) -> int:
        """Length of the (flat, float) observation vector."""

    @property
    @abc.abstractmethod
    def action_space(self) -> ActionSpace:
        """The action space (static: it fixes network shapes)."""

    @abc.abstractmethod
    def reset(self, key: jax.Array, params: TEnvParams) -> tuple[jax.Array, TEnvState]:
        """Start an episode.

        Args:
          key: a PRNG key.
          params: environment parameters.

        Returns:
          ``(obs [observation_size], state)``.
        """

    @abc.abstractmethod
    def step(
        self, key: jax.Array, state: TEnvState, action: jax.Array, params: TEnvParams
    ) -> tuple[jax.Array, TEnvState, jax.Array, jax.Array, jax.Array, dict[str, Any]]:
        """Advance one control step.

        Args:
          key: a PRNG key (unused by deterministic environments).
          state: the current state.
          action: an int32 scalar (discrete) or a float vector ``[dim]``.
          params: environment parameters.

        Returns:
          ``(obs, state, reward, terminated, truncated, info)``: ``reward`` a
          float scalar, ``terminated``/``truncated`` bool scalars, ``info`` a
          dict with at least ``"success"`` (bool scalar).
        """

    def reset_cache(self, params: TEnvParams) -> Any:
        """Work of :meth:`reset` that depends on ``params`` only (default: none).

        Computed once by the auto-reset wrapper and kept in its state; the
        default environment has nothing to cache and returns ``None``.
        """
        del params
        return None

    def reset_with_cache(
        self, key: jax.Array, params: TEnvParams, cache: Any
    ) -> tuple[jax.Array, TEnvState]:
        """:meth:`reset` given ``reset_cache(params)``; must equal ``reset``."""
        del cache
        return self.reset(key, params)
