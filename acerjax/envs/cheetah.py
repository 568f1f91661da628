"""The MJX half-cheetah behind the acerjax :class:`Environment` contract.

A thin adapter over ``brax.envs.get_environment("halfcheetah", backend="mjx")``
(brax 0.14.2, MuJoCo/MJX 3.17.0). Physics, observation and reward are brax's;
the adapter only adds what the contract asks for: a step counter with the
1000-step time limit (``truncated``), ``terminated`` (never: the half-cheetah
cannot fall into a terminal state), action clipping and an ``info`` dict.

The reward is brax's, ``r = (x_after - x_before) / dt - 0.1 * |a|^2`` with
``dt = 0.05`` s (5 MuJoCo steps of 0.01 s per control step), computed from the
*clipped* action ``a = clip(action, -1, 1)``. MuJoCo clamps the controls to the
actuators' ``ctrlrange`` [-1, 1] anyway, so clipping changes no physics; it
keeps the control cost from charging for torque that is never applied (brax
would charge ``0.1 * |action|^2`` on the raw action).

The constraint-solver settings (``opt.iterations``, ``opt.ls_iterations``) are
static fields of the MJX model: they change the compiled program, not a traced
value, so they are constructor arguments, not ``EnvParams``. Cheap settings
can make the simulation blow up (1 iteration with 4 line-search steps did in
1 of 8 random-action episodes); ``info["diverged"]`` reports it, and what to do
about it (cut the episode, drop the learner) is the caller's choice.
"""

from __future__ import annotations

import warnings
from typing import Any

import jax
import jax.numpy as jnp
from brax import envs as brax_envs
from flax import struct

from acerjax.envs.base import BoxActions, Environment

_ACTION_DIM = 6
_OBS_SIZE = 17
# |obs| above this means the simulation blew up: under random actions the
# default solver never exceeds ~31 (8 episodes x 1000 steps), while 1 solver
# iteration with 4 line-search steps went 13 -> 953 -> 1e10 -> NaN in 3 steps.
DIVERGED_OBS = 1e3


@struct.dataclass
class HalfCheetahParams:
    """Parameters of the half-cheetah that may vary between learners.

    Attributes:
      max_steps: episode length in control steps; ``truncated`` is True on the
        step that reaches it (``shape=(), int``).
    """

    max_steps: jax.Array | int = 1000


@struct.dataclass
class HalfCheetahState:
    """Episode state: brax's state and the number of steps taken.

    Attributes:
      brax_state: ``brax.envs.State`` (MJX physics data, obs, reward, metrics).
      time: control steps taken since reset (``shape=(), dtype=int32``).
    """

    brax_state: brax_envs.State
    time: jax.Array


class HalfCheetah(Environment[HalfCheetahState, HalfCheetahParams]):
    """MJX half-cheetah (brax ``halfcheetah``), 17-d observation, 6-d action.

    Observation ``[17]`` (float32): joint positions without the root x
    position (8), then joint velocities (9). Action ``[6]``: torques of the
    back/front thigh, shin and foot, clipped to [-1, 1].

    Args:
      solver_iterations: MJX constraint-solver iterations (``opt.iterations``);
        ``None`` keeps the model's 4.
      ls_iterations: line-search iterations per solver iteration
        (``opt.ls_iterations``); ``None`` keeps the model's 50. Under ``vmap``
        all of them run, converged or not, and 8 reproduced the default's
        physics (to 3e-11 per step) 1.4-3x faster on CPU, while
        ``solver_iterations=1`` changes the physics and can blow up
        (``docs/bench_cheetah_solver.md``).

    Example:
      >>> env = HalfCheetah()
      >>> params = env.default_params
      >>> reset, step = jax.jit(env.reset), jax.jit(env.step)
      >>> obs, state = reset(jax.random.key(0), params)
      >>> obs, state, reward, terminated, truncated, info = step(
      ...     jax.random.key(1), state, jnp.zeros(6), params)
      >>> obs.shape, obs.dtype, reward.dtype, bool(truncated), bool(info["success"])
      ((17,), dtype('float32'), dtype('float32'), False, False)
      >>> HalfCheetah(solver_iterations=1, ls_iterations=4).solver_iterations
      1
    """

    def __init__(
        self,
        solver_iterations: int | None = None,
        ls_iterations: int | None = None,
    ):
        for name, value in (
            ("solver_iterations", solver_iterations),
            ("ls_iterations", ls_iterations),
        ):
            if value is not None and (
                not isinstance(value, int) or isinstance(value, bool) or value < 1
            ):
                raise ValueError(
                    f"{name} must be a positive int or None, got {value!r}"
                )

        with warnings.catch_warnings():
            # brax warns on every model load that its pipelines are in
            # maintenance; known (see the module docstring), and the physics
            # here is MJX's, which is maintained.
            warnings.filterwarnings(
                "ignore", message="Brax System", category=UserWarning
            )
            env = brax_envs.get_environment("halfcheetah", backend="mjx")
        opt = {}
        if solver_iterations is not None:
            opt["opt.iterations"] = solver_iterations
        if ls_iterations is not None:
            opt["opt.ls_iterations"] = ls_iterations
        # brax's step reads `self.sys` at trace time, so replacing it on the
        # freshly built env (as brax's own constructor does for other backends)
        # is all it takes; the fields are static, so each setting compiles anew.
        env.sys = env.sys.tree_replace(opt)
        self._brax_env = env

    @property
    def brax_env(self) -> brax_envs.Env:
        """The wrapped brax environment (with the solver settings applied)."""
        return self._brax_env

    @property
    def solver_iterations(self) -> int:
        """The MJX model's ``opt.iterations``."""
        return int(self._brax_env.sys.opt.iterations)

    @property
    def ls_iterations(self) -> int:
        """The MJX model's ``opt.ls_iterations``."""
        return int(self._brax_env.sys.opt.ls_iterations)

    @property
    def dt(self) -> float:
        """Control time step in seconds (0.05)."""
        return float(self._brax_env.dt)

    @property
    def default_params(self) -> HalfCheetahParams:
        """1000-step episodes, as in the paper's half-cheetah runs."""
        return HalfCheetahParams()

    @property
    def observation_size(self) -> int:
        """17: 8 joint positions (no root x) and 9 joint velocities."""
        return _OBS_SIZE

    @property
    def action_space(self) -> BoxActions:
        """Six torques in [-1, 1]."""
        return BoxActions(_ACTION_DIM, -1.0, 1.0)

    def reset(
        self, key: jax.Array, params: HalfCheetahParams
    ) -> tuple[jax.Array, HalfCheetahState]:
        """Start an episode from brax's noisy initial pose.

        Args:
          key: a PRNG key (typed or raw; brax only splits and samples with it).
          params: environment parameters (unused by reset).

        Returns:
          ``(obs [17] float32, state)`` with ``state.time == 0``.

        Example:
          >>> env = HalfCheetah()
          >>> obs, state = jax.jit(env.reset)(jax.random.key(0), env.default_params)
          >>> obs.shape, int(state.time)
          ((17,), 0)
        """
        del params
        brax_state = self._brax_env.reset(key)
        state = HalfCheetahState(brax_state=brax_state, time=jnp.zeros((), jnp.int32))
        return brax_state.obs, state

    def step(
        self,
        key: jax.Array,
        state: HalfCheetahState,
        action: jax.typing.ArrayLike,
        params: HalfCheetahParams,
    ) -> tuple[
        jax.Array, HalfCheetahState, jax.Array, jax.Array, jax.Array, dict[str, Any]
    ]:
        """Advance one control step (5 MJX physics steps) with a clipped action.

        Args:
          key: a PRNG key (unused: the dynamics are deterministic).
          state: the current state.
          action: ``[6]`` torques; clipped to [-1, 1] before brax sees them.
          params: environment parameters (``max_steps``).

        Returns:
          ``(obs [17], state, reward, terminated, truncated, info)``: ``reward``
          float32 ``()``, ``terminated`` always False, ``truncated`` True once
          ``state.time`` reaches ``params.max_steps``; ``info`` holds
          ``"success"`` (always False), ``"forward_reward"`` (x velocity,
          m/s), ``"ctrl_cost"`` (``0.1 * |a|^2``), ``"x_position"`` and
          ``"diverged"`` (the new observation is non-finite or has an entry
          above ``DIVERGED_OBS`` in magnitude: the physics blew up, which cheap
          solver settings can do; the adapter only reports it), each a
          float32/bool scalar.

        Example:
          >>> env = HalfCheetah()
          >>> params = HalfCheetahParams(max_steps=1)
          >>> _, state = jax.jit(env.reset)(jax.random.key(0), params)
          >>> out = jax.jit(env.step)(jax.random.key(1), state, jnp.ones(6), params)
          >>> bool(out[3]), bool(out[4])
          (False, True)
        """
        del key
        action = jnp.clip(jnp.asarray(action, jnp.float32), -1.0, 1.0)
        # brax's step updates `state.metrics` in place; hand it a copy so the
        # caller's state is never mutated (it matters outside jit).
        brax_in = state.brax_state.replace(metrics=dict(state.brax_state.metrics))
        brax_state = self._brax_env.step(brax_in, action)
        time = state.time + 1
        terminated = jnp.zeros((), jnp.bool_)
        truncated = time >= params.max_steps
        obs = brax_state.obs
        diverged = ~jnp.all(jnp.isfinite(obs)) | jnp.any(jnp.abs(obs) > DIVERGED_OBS)
        metrics = brax_state.metrics
        info = {
            "success": jnp.zeros((), jnp.bool_),
            "forward_reward": metrics["reward_run"],
            "ctrl_cost": -metrics["reward_ctrl"],
            "x_position": metrics["x_position"],
            "diverged": diverged,
        }
        new_state = HalfCheetahState(brax_state=brax_state, time=time)
        return obs, new_state, brax_state.reward, terminated, truncated, info
