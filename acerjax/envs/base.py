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

Actions are checked where they enter ``step``, by the action space's
``check`` (:class:`DiscreteActions`, :class:`BoxActions`): a wrong dtype or
shape is an error naming the space, also under ``jit`` (both are static); a
wrong value is an error when the action is concrete. Under ``jit`` values are
not known: a discrete index outside [0, n) is clipped to the nearest action,
and a non-finite continuous action reaches the dynamics, whose non-finite
state the environment flags. ``space.sample(key)`` draws a valid action.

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
import jax.numpy as jnp

TEnvState = TypeVar("TEnvState")
TEnvParams = TypeVar("TEnvParams")


def _is_concrete(x: jax.Array) -> bool:
    return not isinstance(x, jax.core.Tracer)


def _describe(x: jax.Array) -> str:
    return f"{x.dtype} array of shape {x.shape}"


@dataclasses.dataclass(frozen=True)
class DiscreteActions:
    """A discrete action space with ``n`` actions (actions are int32 scalars).

    Example:
      >>> space = DiscreteActions(6)
      >>> action = space.sample(jax.random.key(0))
      >>> action.dtype, action.shape, bool(space.contains(action))
      (dtype('int32'), (), True)
      >>> space.check(7)
      Traceback (most recent call last):
      ...
      ValueError: DiscreteActions(n=6): action 7 is out of range [0, 6)
    """

    n: int

    def sample(self, key: jax.Array) -> jax.Array:
        """A uniformly drawn action, int32 ``[]``."""
        return jax.random.randint(key, (), 0, self.n, dtype=jnp.int32)

    def contains(self, action: jax.typing.ArrayLike) -> jax.Array:
        """Whether ``action`` is an integer scalar in [0, n) (a bool ``[]``;
        works under ``jit``)."""
        x = jnp.asarray(action)
        if x.shape != () or not jnp.issubdtype(x.dtype, jnp.integer):
            return jnp.zeros((), bool)
        return (x >= 0) & (x < self.n)

    def check(self, action: jax.typing.ArrayLike) -> jax.Array:
        """``action`` as environments use it: an int32 ``[]`` in [0, n).

        The dtype (an integer) and the shape (a scalar) are checked always,
        also while tracing. The range is checked when the value is concrete;
        under ``jit``/``vmap`` it is not known, and an out-of-range index is
        clipped to the nearest valid action (0 or n − 1).

        Raises:
          TypeError: not an integer dtype.
          ValueError: not a scalar, or a concrete value outside [0, n).
        """
        x = jnp.asarray(action)
        if not jnp.issubdtype(x.dtype, jnp.integer):
            raise TypeError(
                f"{self!r}: an action is an integer index in [0, {self.n}), got"
                f" a {_describe(x)}"
            )
        if x.shape != ():
            raise ValueError(
                f"{self!r}: an action is a scalar index in [0, {self.n}), got a"
                f" {_describe(x)} (one environment takes one action; vmap the"
                " step for a batch)"
            )
        if _is_concrete(x) and not 0 <= int(x) < self.n:
            raise ValueError(f"{self!r}: action {int(x)} is out of range [0, {self.n})")
        return jnp.clip(x, 0, self.n - 1).astype(jnp.int32)


@dataclasses.dataclass(frozen=True)
class BoxActions:
    """A continuous action space: float vectors of shape ``(dim,)`` in [low, high].

    ``low``/``high`` document the range the environment is built for; the
    policy, not the environment, decides how to respect it (the paper's
    Gaussian actor penalises means outside the range). A value outside the
    range is not an error: each environment saturates it as its ``step``
    documents (clipped to the range, or, for the paper's half-cheetah, added to
    the PD controller's output and clipped there with a penalty).

    Example:
      >>> space = BoxActions(dim=2, low=-1.0, high=1.0)
      >>> action = space.sample(jax.random.key(0))
      >>> action.shape, bool(space.contains(action))
      ((2,), True)
      >>> space.check(jnp.zeros(3))  # doctest: +ELLIPSIS
      Traceback (most recent call last):
      ...
      ValueError: BoxActions(...): an action has shape (2,), got a float32 ...
    """

    dim: int
    low: float
    high: float

    def sample(self, key: jax.Array) -> jax.Array:
        """An action drawn uniformly from [low, high]^dim, float32 ``[dim]``."""
        return jax.random.uniform(key, (self.dim,), minval=self.low, maxval=self.high)

    def contains(self, action: jax.typing.ArrayLike) -> jax.Array:
        """Whether ``action`` is a real ``[dim]`` vector in [low, high] (a bool
        ``[]``; works under ``jit``)."""
        x = jnp.asarray(action)
        if x.shape != (self.dim,) or not _real(x):
            return jnp.zeros((), bool)
        return jnp.all((x >= self.low) & (x <= self.high))

    def check(self, action: jax.typing.ArrayLike) -> jax.Array:
        """``action`` as environments take it: a real ``[dim]`` vector.

        The dtype (float or integer) and the shape are checked always, also
        while tracing; a concrete value must be finite. Under ``jit``/``vmap``
        a NaN or infinite action is not caught here: it reaches the dynamics,
        whose non-finite state the environment flags (see its ``step``).

        Raises:
          TypeError: not a real (float or integer) dtype.
          ValueError: not of shape ``(dim,)``, or a concrete non-finite value.
        """
        x = jnp.asarray(action)
        if not _real(x):
            raise TypeError(
                f"{self!r}: an action is a real vector of shape ({self.dim},), got"
                f" a {_describe(x)}"
            )
        if x.shape != (self.dim,):
            raise ValueError(
                f"{self!r}: an action has shape ({self.dim},), got a {_describe(x)}"
            )
        if _is_concrete(x) and not bool(jnp.all(jnp.isfinite(x))):
            raise ValueError(f"{self!r}: the action is not finite: {x}")
        return x


def _real(x: jax.Array) -> bool:
    return jnp.issubdtype(x.dtype, jnp.floating) or jnp.issubdtype(x.dtype, jnp.integer)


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
          action: an int32 scalar (discrete) or a float vector ``[dim]``,
            checked by ``self.action_space.check``.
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
