"""Tiny environments for the ACER tests: a 1-D point that must reach a goal.

The point starts near 0, the goal is at ±1 (a random sign, observed), each
step moves the point by ``step_size · a`` with a ∈ {−1, 0, +1} (discrete) or
a ∈ [−1, 1] (continuous). Reward, in the spirit of the octopus task (eq. 19):
``d_t − d_{t+1} − 0.1`` per step (distance gained minus a time cost); the
episode terminates with success when |x − goal| < ``goal_tolerance`` and is
truncated after ``max_steps``. A random policy rarely reaches the goal
(return ≈ −0.1 · max_steps); a good one needs ≈ 9 steps (return ≈ 0).

``nan_at_step`` (an env *parameter*, so one learner of a vmapped batch can get
it) makes the observation NaN from that step on, to test fault isolation.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from acerjax.envs.base import BoxActions, DiscreteActions, Environment


@struct.dataclass
class PointParams:
    max_steps: Any = 100
    step_size: Any = 0.05
    goal_tolerance: Any = 0.05
    time_cost: Any = 0.05
    nan_at_step: Any = -1


@struct.dataclass
class PointState:
    x: jax.Array
    goal: jax.Array
    time: jax.Array


class PointMass(Environment):
    """1-D point reaching a goal at ±1; ``discrete`` picks the action space."""

    def __init__(self, discrete: bool = True):
        self.discrete = discrete

    @property
    def default_params(self) -> PointParams:
        return PointParams()

    @property
    def observation_size(self) -> int:
        return 2

    @property
    def action_space(self):
        if self.discrete:
            return DiscreteActions(3)
        return BoxActions(dim=1, low=-1.0, high=1.0)

    def _obs(self, state: PointState, params: PointParams) -> jax.Array:
        obs = jnp.stack([state.x, state.goal]).astype(jnp.float32)
        broken = (params.nan_at_step >= 0) & (state.time >= params.nan_at_step)
        return jnp.where(broken, jnp.nan, obs)

    def reset(self, key, params):
        key_x, key_goal = jax.random.split(key)
        x = jax.random.uniform(key_x, (), jnp.float32, -0.3, 0.3)
        goal = jnp.where(jax.random.bernoulli(key_goal), 1.0, -1.0).astype(jnp.float32)
        state = PointState(x=x, goal=goal, time=jnp.int32(0))
        return self._obs(state, params), state

    def step(self, key, state, action, params):
        del key
        if self.discrete:
            move = jnp.asarray(action, jnp.float32) - 1.0
        else:
            move = jnp.clip(jnp.asarray(action, jnp.float32).reshape(()), -1.0, 1.0)
        x = state.x + params.step_size * move
        d_before = jnp.abs(state.x - state.goal)
        d_after = jnp.abs(x - state.goal)
        success = d_after < params.goal_tolerance
        time = state.time + 1
        reward = d_before - d_after - params.time_cost
        new_state = PointState(x=x, goal=state.goal, time=time)
        truncated = ~success & (time >= params.max_steps)
        info = {"success": success}
        return self._obs(new_state, params), new_state, reward, success, truncated, info


class CountingEnv(Environment):
    """Deterministic env for wrapper tests: obs = [episode id, time]; ends at 3.

    Step t of an episode gives reward t; the episode terminates after 3 steps
    when ``params`` says so, else it is truncated after 3 steps.
    """

    def __init__(self, terminate: bool = True):
        self.terminate = terminate

    @property
    def default_params(self):
        return PointParams(max_steps=3)

    @property
    def observation_size(self) -> int:
        return 2

    @property
    def action_space(self):
        return DiscreteActions(2)

    def reset(self, key, params):
        # The episode id comes from the key, so resets are distinguishable.
        episode = jax.random.randint(key, (), 0, 1_000_000).astype(jnp.float32)
        state = PointState(x=episode, goal=jnp.float32(0.0), time=jnp.int32(0))
        return jnp.stack([episode, jnp.float32(0.0)]), state

    def step(self, key, state, action, params):
        del key, action
        time = state.time + 1
        new_state = state.replace(time=time)
        end = time >= params.max_steps
        obs = jnp.stack([state.x, time.astype(jnp.float32)])
        terminated = end if self.terminate else jnp.bool_(False)
        truncated = jnp.bool_(False) if self.terminate else end
        info = {"success": end}
        return obs, new_state, time.astype(jnp.float32), terminated, truncated, info
