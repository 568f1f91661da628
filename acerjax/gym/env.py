"""One acerjax environment as a ``gymnasium.Env``: NumPy in and out, jitted inside.

:class:`JaxEnv` holds a JAX environment (the gymnax-style contract of
:mod:`acerjax.envs.base`), its parameters, and the jitted ``reset`` and
``step``; it adds nothing to the transition. ``terminated`` and ``truncated``
are the JAX environment's own (its time limit included, so no ``TimeLimit``
wrapper is registered), and it does not reset by itself: after an episode
end call :meth:`reset`, as Gymnasium asks.

Seeding follows Gymnasium: ``reset(seed=s)`` restarts the PRNG stream from
``jax.random.key(s)``; ``reset()`` goes on with the stream (a first
``reset()`` without a seed draws one from ``self.np_random``). Each reset
and each step takes one split of the stream:

    key = jax.random.key(s)
    key, k = jax.random.split(key); obs, state = env.reset(k, params)
    key, k = jax.random.split(key); obs, state, ... = env.step(k, state, a, params)
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from typing import Any

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np

from acerjax.envs.base import BoxActions, DiscreteActions, Environment


def action_space(env: Environment, dtype: np.dtype) -> gymnasium.spaces.Space:
    """The Gymnasium space of the JAX environment's action space."""
    space = env.action_space
    if isinstance(space, DiscreteActions):
        return gymnasium.spaces.Discrete(space.n)
    if isinstance(space, BoxActions):
        return gymnasium.spaces.Box(space.low, space.high, (space.dim,), dtype)
    raise TypeError(f"no Gymnasium space for {space!r}")


def action_dtype(space: gymnasium.spaces.Space) -> np.dtype:
    """The dtype the JAX environment takes actions in (int32 indices)."""
    return (
        np.dtype(np.int32)
        if isinstance(space, gymnasium.spaces.Discrete)
        else space.dtype
    )


def observation_space(env: Environment, dtype: np.dtype) -> gymnasium.spaces.Box:
    """An unbounded ``Box`` of the environment's observation size and dtype."""
    return gymnasium.spaces.Box(-np.inf, np.inf, (env.observation_size,), dtype)


def keyed(fn: Callable) -> Callable:
    """``fn(key, *args)`` as ``(key, *args) -> (next key, *fn(split, *args))``.

    The split of the stream happens inside the jitted call: one dispatch a
    step.
    """

    def stepped(key, *args):
        key, key_fn = jax.random.split(key)
        return (key, *fn(key_fn, *args))

    return stepped


def scope(x64: bool):
    """The JAX precision an environment runs under (float64 only within it)."""
    return jax.enable_x64(True) if x64 else contextlib.nullcontext()


class JaxEnv(gymnasium.Env):
    """A JAX environment as a Gymnasium environment.

    Args:
      env: the JAX environment.
      params: its parameters (default ``env.default_params``).
      render_mode: ``None`` or ``"rgb_array"`` (needs ``frame``).
      frame: ``frame(state) -> [H, W, 3] uint8``, the environment's renderer.
      x64: run the environment in float64 (inside ``jax.enable_x64``; the
        rest of the process keeps its own setting).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 25}

    def __init__(
        self,
        env: Environment,
        params: Any = None,
        *,
        render_mode: str | None = None,
        frame: Callable[[Any], np.ndarray] | None = None,
        x64: bool = False,
    ):
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(
                f"render_mode must be None or one of {self.metadata['render_modes']}"
                f", got {render_mode!r}"
            )
        self.env, self.x64, self._frame, self.render_mode = env, x64, frame, render_mode
        with scope(x64):
            self.params = env.default_params if params is None else params
            self._reset = jax.jit(keyed(env.reset))
            self._step = jax.jit(keyed(env.step))
            # The dtype the environment computes in: one reset's observation.
            obs = jax.eval_shape(env.reset, jax.random.key(0), self.params)[0]
        self.observation_space = observation_space(env, obs.dtype)
        self.action_space = action_space(env, obs.dtype)
        self._action_dtype = action_dtype(self.action_space)
        self._key: jax.Array | None = None
        self._state = None

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Starts an episode; returns ``(obs, info)``."""
        super().reset(seed=seed)
        if seed is not None or self._key is None:
            if seed is None:
                seed = int(self.np_random.integers(2**31))
            self._key = jax.random.key(seed)
        with scope(self.x64):
            self._key, obs, self._state = self._reset(self._key, self.params)
        return np.asarray(obs), {}

    def step(self, action):
        """One step; returns ``(obs, reward, terminated, truncated, info)``."""
        if self._state is None:
            raise gymnasium.error.ResetNeeded("call reset() before step()")
        with scope(self.x64):
            action = jnp.asarray(action, self._action_dtype)
            self._key, obs, self._state, *out = self._step(
                self._key, self._state, action, self.params
            )
        # One transfer of everything the caller gets.
        obs, reward, terminated, truncated, info = jax.device_get((obs, *out))
        return obs, float(reward), bool(terminated), bool(truncated), info

    def render(self) -> np.ndarray | None:
        """The current state as an RGB image (``render_mode="rgb_array"``)."""
        if self.render_mode is None:
            gymnasium.logger.warn("render() without a render_mode draws nothing")
            return None
        if self._state is None:
            raise gymnasium.error.ResetNeeded("call reset() before render()")
        return self._frame(jax.device_get(self._state))

    @property
    def state(self) -> Any:
        """The JAX environment's current state."""
        return self._state
