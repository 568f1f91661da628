"""A batch of one acerjax environment as a ``gymnasium.vector.VectorEnv``.

The whole batch steps in one jitted call: ``jit(vmap(step))`` of the
environment under :class:`~acerjax.envs.wrappers.AutoResetWrapper`, so a
sub-environment whose episode ended is reset in the same step
(``metadata["autoreset_mode"]`` is ``SAME_STEP``): the returned observation is
the reset one, ``info["final_obs"]`` holds the true last observation where
``info["_final_obs"]`` is set. Seeding: ``reset(seed=s)`` gives
sub-environment ``i`` the stream ``jax.random.split(jax.random.key(s), n)[i]``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

from acerjax.envs.base import Environment
from acerjax.envs.wrappers import AutoResetWrapper
from acerjax.gym.env import (
    action_dtype,
    action_space,
    keyed,
    observation_space,
    scope,
)

AXIS = "envs"


class JaxVectorEnv(gymnasium.vector.VectorEnv):
    """``num_envs`` copies of a JAX environment, stepped by one jitted call.

    Args:
      env: the JAX environment.
      num_envs: the batch size.
      params: its parameters, shared by the batch (default ``default_params``).
      render_mode: ``None`` or ``"rgb_array"`` (needs ``frame``; draws each
        sub-environment).
      frame: ``frame(state) -> [H, W, 3] uint8`` of one sub-environment.
      x64: run in float64 (inside ``jax.enable_x64``).
    """

    metadata = {
        "render_modes": ["rgb_array"],
        "autoreset_mode": AutoresetMode.SAME_STEP,
    }

    def __init__(
        self,
        env: Environment,
        num_envs: int,
        params: Any = None,
        *,
        render_mode: str | None = None,
        frame: Callable[[Any], np.ndarray] | None = None,
        x64: bool = False,
    ):
        if not isinstance(num_envs, int) or num_envs < 1:
            raise ValueError(f"num_envs must be an int >= 1, got {num_envs!r}")
        self.num_envs, self.x64, self.render_mode = num_envs, x64, render_mode
        self._frame = frame
        wrapped = AutoResetWrapper(env, batch_axis=AXIS)
        with scope(x64):
            self.params = env.default_params if params is None else params
            self._reset = jax.jit(jax.vmap(keyed(wrapped.reset), in_axes=(0, None)))
            self._step = jax.jit(
                jax.vmap(keyed(wrapped.step), in_axes=(0, 0, 0, None), axis_name=AXIS)
            )
            obs = jax.eval_shape(env.reset, jax.random.key(0), self.params)[0]
        self.single_observation_space = observation_space(env, obs.dtype)
        self.single_action_space = action_space(env, obs.dtype)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self._action_dtype = action_dtype(self.single_action_space)
        self._keys: jax.Array | None = None
        self._state = None

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Resets every sub-environment; returns ``(obs [n, ...], info)``."""
        if seed is not None or self._keys is None:
            if seed is None:
                seed = int(np.random.default_rng().integers(2**31))
            self._np_random, _ = gymnasium.utils.seeding.np_random(seed)
            self._keys = jax.random.split(jax.random.key(seed), self.num_envs)
        with scope(self.x64):
            self._keys, obs, self._state = self._reset(self._keys, self.params)
        return np.asarray(obs), {}

    def step(self, actions):
        """Steps the batch: ``(obs, rewards, terminations, truncations, info)``."""
        if self._state is None:
            raise gymnasium.error.ResetNeeded("call reset() before step()")
        with scope(self.x64):
            actions = jnp.asarray(actions, self._action_dtype)
            self._keys, obs, self._state, reward, terminated, truncated, info = (
                self._step(self._keys, self._state, actions, self.params)
            )
        obs, reward, terminated, truncated, info = jax.device_get(
            (obs, reward, terminated, truncated, info)
        )
        done = terminated | truncated
        final = info.pop("next_obs")
        info = {k: np.asarray(v) for k, v in info.items()}
        if done.any():
            info |= {"final_obs": final, "_final_obs": done}
        return obs, reward, terminated, truncated, info

    def render(self) -> tuple[np.ndarray, ...] | None:
        """One RGB image per sub-environment (``render_mode="rgb_array"``)."""
        if self.render_mode is None:
            return None
        states = jax.device_get(self._state.env_state)
        return tuple(
            self._frame(jax.tree.map(lambda x, i=i: x[i], states))
            for i in range(self.num_envs)
        )

    @property
    def state(self) -> Any:
        """The batch's state: the auto-reset wrapper's, ``[num_envs]`` leaves."""
        return self._state
