"""Environment wrappers: auto-reset for learners that run through episode ends.

The learner steps its environment inside ``lax.scan`` and never stops, so after
a step that terminated or was truncated the episode must restart. The replay
database, however, needs the *true* next state s′ of that last step (its value
is bootstrapped after a time-limit cut), while the next action must be chosen
from the reset observation. :class:`AutoResetWrapper` returns both.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from acerjax.envs.base import ActionSpace, Environment


@struct.dataclass
class AutoResetState:
    """The wrapped environment's state and its :meth:`reset_cache` result.

    Attributes:
      env_state: the wrapped environment's state.
      reset_cache: ``env.reset_cache(params)``, computed once at :meth:`reset`
        (it depends on ``params`` only), so the reset computed on every step
        under ``vmap`` stays cheap.
    """

    env_state: Any
    reset_cache: Any


class AutoResetWrapper(Environment):
    """Reset after every ``terminated or truncated`` step; keep the true s′ in info.

    ``step`` returns ``(obs, state, reward, terminated, truncated, info)`` where
    ``obs``/``state`` are the reset ones after an episode end (the next action
    is chosen from them) and ``info["next_obs"]`` is always the true s′ of the
    transition (the one to store in the replay tuple). ``reward``,
    ``terminated``, ``truncated`` and the other ``info`` entries are those of
    the step itself.

    Under ``vmap`` a reset branch is computed every step and selected with
    ``jnp.where`` (a ``lax.cond`` would be lowered to the same select).

    Example (any environment; the ACER learner wraps its own)::

      env = AutoResetWrapper(some_env)
      obs, state, r, term, trunc, info = env.step(key, state, action, params)
      s_next = info["next_obs"]  # store this s′; act next from obs
    """

    def __init__(self, env: Environment):
        self.env = env

    @property
    def default_params(self) -> Any:
        """The wrapped environment's parameters."""
        return self.env.default_params

    @property
    def observation_size(self) -> int:
        """The wrapped environment's observation size."""
        return self.env.observation_size

    @property
    def action_space(self) -> ActionSpace:
        """The wrapped environment's action space."""
        return self.env.action_space

    def reset(self, key: jax.Array, params: Any) -> tuple[jax.Array, AutoResetState]:
        """Start an episode (the wrapped ``reset``) and cache its static work."""
        cache = self.env.reset_cache(params)
        obs, env_state = self.env.reset_with_cache(key, params, cache)
        return obs, AutoResetState(env_state=env_state, reset_cache=cache)

    def step(self, key: jax.Array, state: Any, action: jax.Array, params: Any):
        """One step; after an episode end, the reset observation and state.

        Args:
          key: a PRNG key (split once into a step key and a reset key).
          state: the current state.
          action: the action.
          params: environment parameters.

        Returns:
          ``(obs, state, reward, terminated, truncated, info)`` with
          ``info["next_obs"]`` the true s′ (``[observation_size]``).
        """
        key_step, key_reset = jax.random.split(key)
        next_obs, next_state, reward, terminated, truncated, info = self.env.step(
            key_step, state.env_state, action, params
        )
        reset_obs, reset_state = self.env.reset_with_cache(
            key_reset, params, state.reset_cache
        )
        done = jnp.logical_or(terminated, truncated)
        env_state = jax.tree.map(
            lambda r, s: jnp.where(done, r, s), reset_state, next_state
        )
        state = AutoResetState(env_state=env_state, reset_cache=state.reset_cache)
        obs = jnp.where(done, reset_obs, next_obs)
        info = {**info, "next_obs": next_obs}
        return obs, state, reward, terminated, truncated, info
