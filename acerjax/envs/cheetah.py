"""The MuJoCo half-cheetah behind the acerjax :class:`Environment` contract.

Built on MuJoCo directly (``mujoco.mjx`` or the C engine), with brax 0.14.2's
``halfcheetah`` model, initial-state noise, observation and reward, so results
compare with Brax's SAC/PPO numbers; brax itself is not needed.

* Observation ``[17]``: ``qpos[1:]`` (all joint positions but the root x) and
  ``qvel`` (9).
* Reward: ``r = (x_t - x_{t-1}) / dt - 0.1 |a|^2`` with ``dt = frame_skip *
  0.01`` s and ``x`` the torso's x at the last forward pass of a control step
  (brax reads ``data.xpos`` after ``mjx.step``; MuJoCo computes it before the
  step's integration). Summed over an episode the first term is the distance
  run divided by ``dt``, so the reward per step is the forward speed (m/s)
  minus the control cost. The cost is charged on the *clipped* action ``a =
  clip(action, -1, 1)``: MuJoCo clamps the controls to ``ctrlrange`` anyway,
  so clipping changes no physics, and the cost charges only applied torque.
* ``terminated`` never (the half-cheetah cannot fall into a terminal state);
  ``truncated`` at ``params.max_steps``.

Time scales (:data:`TIME_SCALES`): brax steps the policy every 5 MuJoCo steps
of 0.01 s (0.05 s) for 1000 steps; the paper (Wawrzyński & Tanwani 2013,
Section 6.2) every 0.02 s (``frame_skip=2``) for 250-step episodes, 3500 of
them (17 500 s of simulated time). Both presets get that simulated time.

Physics backends (``backend``): ``"jax"``, MJX's JAX implementation (any
device); ``"warp"``, MJX's MuJoCo Warp implementation (CUDA GPUs, needs
``warp-lang``); ``"c"``, MuJoCo's C engine through ``jax.pure_callback``
(:mod:`acerjax.envs.cheetah_c`, host only). ``"auto"`` picks ``"c"`` when JAX
runs on the CPU and ``"jax"`` otherwise. All step the same model with the
same state (``qpos``, ``qvel``, the solver's warm start), so they agree per
step to float32 rounding (``tests/envs/test_cheetah.py``).

The constraint-solver settings (``opt.iterations``, ``opt.ls_iterations``)
change the compiled program, so they are constructor arguments, not
``EnvParams``. Cheap settings can make the simulation blow up (1 iteration
with 4 line-search steps did in 1 of 8 random-action episodes);
``info["diverged"]`` reports it.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

try:
    import mujoco
    from mujoco import mjx
except ImportError as err:
    raise ImportError(
        "the MJX half-cheetah (acerjax.envs.cheetah) needs the optional mjx"
        " extra: pip install 'acerjax[mjx]'"
    ) from err

from acerjax.envs.base import BoxActions, Environment
from acerjax.envs.cheetah_c import CEngine
from acerjax.envs.cheetah_model import load_model

_ACTION_DIM = 6
_OBS_SIZE = 17
_RESET_NOISE = 0.1  # brax: U(-0.1, 0.1) on qpos, N(0, 0.1^2) on qvel
_CTRL_COST = 0.1
# |obs| above this means the simulation blew up: under random actions the
# default solver never exceeds ~31 (8 episodes x 1000 steps), while 1 solver
# iteration with 4 line-search steps went 13 -> 953 -> 1e10 -> NaN in 3 steps.
DIVERGED_OBS = 1e3
BACKENDS = ("auto", "jax", "warp", "c")


@dataclasses.dataclass(frozen=True)
class TimeScale:
    """Control interval and episode budget of a half-cheetah run.

    Attributes:
      frame_skip: MuJoCo steps of 0.01 s per control step.
      max_steps: control steps per episode (then ``truncated``).
      episodes: episodes per learner in a full run.
    """

    frame_skip: int
    max_steps: int
    episodes: int

    @property
    def dt(self) -> float:
        """Control interval in seconds."""
        return 0.01 * self.frame_skip

    @property
    def env_steps(self) -> int:
        """Control steps per learner in a full run."""
        return self.max_steps * self.episodes

    @property
    def simulated_seconds(self) -> float:
        """Simulated time of a full run (17 500 s for both presets)."""
        return self.env_steps * self.dt


TIME_SCALES = {
    # Brax's halfcheetah: 0.05 s, 1000-step episodes; 350 of them simulate
    # as long as the paper's run.
    "brax": TimeScale(frame_skip=5, max_steps=1000, episodes=350),
    # The paper: 0.02 s, 250-step episodes, 3500 episodes = 8.75e5 steps.
    "paper": TimeScale(frame_skip=2, max_steps=250, episodes=3500),
}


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
    """What the physics carries from one control step to the next.

    Attributes:
      qpos: ``[9]`` float32 joint positions (rootx, rootz, rooty, 6 legs).
      qvel: ``[9]`` float32 joint velocities.
      qacc_warmstart: ``[9]`` float32 the constraint solver's warm start
        (the last MuJoCo step's ``qacc``; zeros after a reset).
      x_position: ``()`` float32 torso x at the last forward pass (the
        reward's reference point).
      time: ``()`` int32 control steps taken since reset.
    """

    qpos: jax.Array
    qvel: jax.Array
    qacc_warmstart: jax.Array
    x_position: jax.Array
    time: jax.Array


def _check_positive_int(name: str, value: Any, optional: bool) -> None:
    if value is None and optional:
        return
    if not isinstance(value, int) or isinstance(value, bool) or value < 1:
        none = " or None" if optional else ""
        raise ValueError(f"{name} must be a positive int{none}, got {value!r}")


def resolve_backend(backend: str) -> str:
    """``"auto"`` -> ``"c"`` on the CPU, ``"jax"`` elsewhere; others unchanged."""
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    if backend == "auto":
        return "c" if jax.default_backend() == "cpu" else "jax"
    return backend


class HalfCheetah(Environment[HalfCheetahState, HalfCheetahParams]):
    """MuJoCo half-cheetah (brax's ``halfcheetah``), 17-d observation, 6-d action.

    Observation ``[17]`` (float32): joint positions without the root x
    position (8), then joint velocities (9). Action ``[6]``: torques of the
    back/front thigh, shin and foot, clipped to [-1, 1].

    Args:
      frame_skip: MuJoCo steps of 0.01 s per control step (brax: 5; the
        paper's 0.02 s: 2).
      max_steps: the default episode length of :attr:`default_params`.
      solver_iterations: constraint-solver iterations (``opt.iterations``);
        ``None`` keeps the model's 4.
      ls_iterations: line-search iterations per solver iteration
        (``opt.ls_iterations``); ``None`` keeps MuJoCo's 50. Under ``vmap``
        MJX runs all of them, converged or not; 8 reproduced the default's
        physics (to 3e-11 per step), while ``solver_iterations=1`` changes
        the physics and can blow up (``docs/bench_cheetah_solver.md``).
      backend: ``"auto"``, ``"jax"``, ``"warp"`` or ``"c"`` (module docstring).
      c_threads: threads of the C engine (``CEngine(threads=...)``): more than
        1 steps a batch's environments in parallel, with the same results bit
        for bit. MJX backends ignore it.

    Example:
      >>> env = HalfCheetah.from_time_scale("paper", backend="jax")
      >>> env.frame_skip, env.dt, env.default_params.max_steps
      (2, 0.02, 250)
      >>> params = env.default_params
      >>> obs, state = jax.jit(env.reset)(jax.random.key(0), params)
      >>> obs, state, reward, terminated, truncated, info = jax.jit(env.step)(
      ...     jax.random.key(1), state, jnp.zeros(6), params)
      >>> obs.shape, obs.dtype, reward.dtype, bool(truncated), bool(info["success"])
      ((17,), dtype('float32'), dtype('float32'), False, False)
    """

    def __init__(
        self,
        frame_skip: int = 5,
        max_steps: int = 1000,
        solver_iterations: int | None = None,
        ls_iterations: int | None = None,
        backend: str = "auto",
        c_threads: int = 1,
    ):
        _check_positive_int("frame_skip", frame_skip, optional=False)
        _check_positive_int("max_steps", max_steps, optional=False)
        _check_positive_int("solver_iterations", solver_iterations, optional=True)
        _check_positive_int("ls_iterations", ls_iterations, optional=True)
        _check_positive_int("c_threads", c_threads, optional=False)
        self._backend = resolve_backend(backend)
        self._frame_skip = frame_skip
        self._max_steps = max_steps
        self._mj_model = load_model(solver_iterations, ls_iterations)
        if self._backend == "c":
            self._c_engine = CEngine(self._mj_model, frame_skip, threads=c_threads)
            self._physics = self._c_engine.step
        else:
            self._c_engine = None
            self._physics = self._make_mjx_physics(self._backend)

    @classmethod
    def from_time_scale(cls, name: str, **kwargs: Any) -> HalfCheetah:
        """The half-cheetah at a named :data:`TIME_SCALES` preset.

        Args:
          name: ``"brax"`` (0.05 s, 1000 steps) or ``"paper"`` (0.02 s, 250).
          **kwargs: the other constructor arguments (solver, backend).
        """
        if name not in TIME_SCALES:
            raise ValueError(f"time scale must be one of {list(TIME_SCALES)}")
        scale = TIME_SCALES[name]
        return cls(frame_skip=scale.frame_skip, max_steps=scale.max_steps, **kwargs)

    def _make_mjx_physics(self, impl: str):
        """``physics(qpos, qvel, warm, ctrl) -> (qpos, qvel, warm, x)`` on MJX."""
        model = mjx.put_model(self._mj_model, impl=impl)
        # The state above is all that mjx.step reads, so every control step
        # starts from the same all-zero template (built once, outside jit;
        # MJX's Warp data must be built from the MjModel on the host).
        template = mjx.make_data(self._mj_model if impl == "warp" else model, impl=impl)
        frame_skip = self._frame_skip

        def physics(qpos, qvel, qacc_warmstart, ctrl):
            data = template.replace(
                qpos=qpos, qvel=qvel, qacc_warmstart=qacc_warmstart, ctrl=ctrl
            )

            def mujoco_step(data, _):
                return mjx.step(model, data), None

            data = jax.lax.scan(mujoco_step, data, None, length=frame_skip)[0]
            # xpos is the last step's forward pass, before its integration.
            return data.qpos, data.qvel, data.qacc_warmstart, data.xpos[1, 0]

        return physics

    @property
    def mj_model(self) -> mujoco.MjModel:
        """The compiled MuJoCo model (with the solver settings applied)."""
        return self._mj_model

    @property
    def c_engine(self) -> CEngine | None:
        """The C engine of ``backend="c"`` (its host step, threads); else None."""
        return self._c_engine

    @property
    def backend(self) -> str:
        """The physics backend in use: ``"jax"``, ``"warp"`` or ``"c"``."""
        return self._backend

    @property
    def frame_skip(self) -> int:
        """MuJoCo steps per control step."""
        return self._frame_skip

    @property
    def solver_iterations(self) -> int:
        """The model's ``opt.iterations``."""
        return int(self._mj_model.opt.iterations)

    @property
    def ls_iterations(self) -> int:
        """The model's ``opt.ls_iterations``."""
        return int(self._mj_model.opt.ls_iterations)

    @property
    def dt(self) -> float:
        """Control interval in seconds (``frame_skip * 0.01``)."""
        return round(float(self._mj_model.opt.timestep) * self._frame_skip, 12)

    @property
    def default_params(self) -> HalfCheetahParams:
        """Episodes of the constructor's ``max_steps`` (brax's 1000 by default)."""
        return HalfCheetahParams(max_steps=self._max_steps)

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

        ``qpos = qpos0 + U(-0.1, 0.1)``, ``qvel = 0.1 N(0, 1)``, with brax's
        key splits, so a key gives brax's initial state. No physics runs: the
        observation is the state, and the torso's x is ``qpos[0]``.

        Args:
          key: a PRNG key (typed or raw).
          params: environment parameters (unused by reset).

        Returns:
          ``(obs [17] float32, state)`` with ``state.time == 0``.
        """
        del params
        _, key_qpos, key_qvel = jax.random.split(key, 3)
        nq, nv = self._mj_model.nq, self._mj_model.nv
        qpos = jnp.asarray(self._mj_model.qpos0, jnp.float32) + jax.random.uniform(
            key_qpos, (nq,), minval=-_RESET_NOISE, maxval=_RESET_NOISE
        )
        qvel = _RESET_NOISE * jax.random.normal(key_qvel, (nv,))
        state = HalfCheetahState(
            qpos=qpos,
            qvel=qvel,
            qacc_warmstart=jnp.zeros((nv,), jnp.float32),
            # The slide joint rootx moves the torso along x from 0.
            x_position=qpos[0],
            time=jnp.zeros((), jnp.int32),
        )
        return self._obs(state), state

    @staticmethod
    def _obs(state: HalfCheetahState) -> jax.Array:
        return jnp.concatenate([state.qpos[1:], state.qvel])

    def step(
        self,
        key: jax.Array,
        state: HalfCheetahState,
        action: jax.typing.ArrayLike,
        params: HalfCheetahParams,
    ) -> tuple[
        jax.Array, HalfCheetahState, jax.Array, jax.Array, jax.Array, dict[str, Any]
    ]:
        """Advance one control step (``frame_skip`` MuJoCo steps).

        Args:
          key: a PRNG key (unused: the dynamics are deterministic).
          state: the current state.
          action: ``[6]`` torques, checked by ``action_space.check``; clipped
            to [-1, 1].
          params: environment parameters (``max_steps``).

        Returns:
          ``(obs [17], state, reward, terminated, truncated, info)``: ``reward``
          float32 ``()``, ``terminated`` always False, ``truncated`` True once
          ``state.time`` reaches ``params.max_steps``; ``info`` holds
          ``"success"`` (always False), ``"forward_reward"`` and
          ``"forward_speed"`` (both the x velocity, m/s), ``"ctrl_cost"``
          (``0.1 * |a|^2``), ``"x_position"`` and
          ``"diverged"`` (the new observation is non-finite or has an entry
          above ``DIVERGED_OBS`` in magnitude: the physics blew up, which cheap
          solver settings can do; the environment only reports it), each a
          float32/bool scalar.

        Example:
          >>> env = HalfCheetah(backend="jax")
          >>> params = HalfCheetahParams(max_steps=1)
          >>> _, state = jax.jit(env.reset)(jax.random.key(0), params)
          >>> out = jax.jit(env.step)(jax.random.key(1), state, jnp.ones(6), params)
          >>> bool(out[3]), bool(out[4])
          (False, True)
        """
        del key
        action = jnp.asarray(self.action_space.check(action), jnp.float32)
        action = jnp.clip(action, -1.0, 1.0)
        qpos, qvel, warm, x = self._physics(
            state.qpos, state.qvel, state.qacc_warmstart, action
        )
        new_state = HalfCheetahState(
            qpos=qpos, qvel=qvel, qacc_warmstart=warm, x_position=x, time=state.time + 1
        )
        # brax's dt: the float32 timestep times frame_skip.
        dt = jnp.float32(self._mj_model.opt.timestep) * self._frame_skip
        forward_reward = (x - state.x_position) / dt
        ctrl_cost = _CTRL_COST * jnp.sum(jnp.square(action))
        obs = self._obs(new_state)
        diverged = ~jnp.all(jnp.isfinite(obs)) | jnp.any(jnp.abs(obs) > DIVERGED_OBS)
        info = {
            "success": jnp.zeros((), jnp.bool_),
            "forward_reward": forward_reward,
            "forward_speed": forward_reward,  # m/s, the CSV's forward_speed
            "ctrl_cost": ctrl_cost,
            "x_position": x,
            "diverged": diverged,
        }
        terminated = jnp.zeros((), jnp.bool_)
        truncated = new_state.time >= params.max_steps
        return obs, new_state, forward_reward - ctrl_cost, terminated, truncated, info
