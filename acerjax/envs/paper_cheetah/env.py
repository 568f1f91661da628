"""``PaperHalfCheetah``: the paper's half-cheetah (dotRL's simulator) as an environment.

The walker of Wawrzyński (2009) as dotRL's ``HalfCheetah.cs`` runs it: 10
point masses, 9 rigid links, event-driven ground contact and joint limits
(:mod:`acerjax.envs.paper_cheetah.walker`), one control step = 10 sub-steps
of 0.002 s under the StabilizedPD control law.

float64: the simulator is double precision (its contact and limit events
compare against 3·10⁻⁵ and 0.01 thresholds, and a last-bit change grows to
10⁻⁶ within ~150 steps), so the environment needs ``jax_enable_x64``; it
refuses to be built or traced without it (:func:`require_x64`). The learner
stays float32: it casts observations to float32 and keeps its networks,
hyperparameters and replay database in float32 under x64 too, so a script
enables x64 once before anything compiles (``experiments/cheetah.py --env
paper`` does) and nothing else changes.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from acerjax.envs.base import BoxActions, Environment
from acerjax.envs.paper_cheetah.observation import (
    OBSERVATION_SIZE,
    raw_observation,
    standardize,
    state_ok,
)
from acerjax.envs.paper_cheetah.reward import RewardParams, reward_terms
from acerjax.envs.paper_cheetah.walker import (
    ControlParams,
    WalkerState,
    control_step,
    start_state,
    translate,
    validate_control_params,
)

ACTION_DIM = 6
CONTROL_DT = 0.02  # s per control step (HalfCheetah.cs externalDiscretization)
EPISODE_STEPS = 500  # dotRL's EpisodeStepCountLimit (Examples/*.et)
PHYSICS = ("xla", "pallas")  # the reference port, or the fused control step

X64_MESSAGE = (
    "PaperHalfCheetah simulates in float64 and needs jax_enable_x64: call "
    "jax.config.update('jax_enable_x64', True) before building or tracing it "
    "(the ACER learner stays float32 under x64)"
)


def require_x64() -> None:
    """Raises ``RuntimeError`` (:data:`X64_MESSAGE`) unless float64 is enabled.

    Honours both the global flag and a ``jax.enable_x64(True)`` context.
    """
    if jax.dtypes.canonicalize_dtype(jnp.float64) != jnp.float64:
        raise RuntimeError(X64_MESSAGE)


@struct.dataclass
class PaperCheetahParams:
    """Parameters of the paper's half-cheetah that may vary between learners.

    Attributes:
      control: the StabilizedPD control law (dotRL's defaults).
      reward: the reward's weights (dotRL's defaults).
      max_steps: episode length; ``truncated`` on the step that reaches it.
      shift_at: when joint 4's x exceeds it after a step, the walker is moved
        by ``shift_by`` along x (keeps coordinates small; no effect on the
        observation or the reward).
      shift_by: that shift (m).
      success_speed: ``info["success"]`` once the trunk's mean forward speed
        since the reset reaches it (m/s; the paper's learnt run is ≈ 6.5).
    """

    control: ControlParams = struct.field(default_factory=ControlParams)
    reward: RewardParams = struct.field(default_factory=RewardParams)
    max_steps: jax.Array | int = EPISODE_STEPS
    shift_at: jax.Array | float = 6.0
    shift_by: jax.Array | float = -5.0
    success_speed: jax.Array | float = 6.0


def validate_params(params: PaperCheetahParams) -> None:
    """Raises ``ValueError`` naming the field if concrete ``params`` are unusable.

    Traced params (inside ``jit``/``vmap``) are not checked: validate them
    where they are built.
    """
    try:
        concrete = jax.tree.map(np.asarray, params)
    except (jax.errors.TracerArrayConversionError, jax.errors.ConcretizationTypeError):
        return
    validate_control_params(concrete.control)
    steps = concrete.max_steps
    if steps.shape != () or not np.issubdtype(steps.dtype, np.integer) or steps < 1:
        raise ValueError(
            f"PaperCheetahParams.max_steps must be an int >= 1, got {steps!r}"
        )
    for field in dataclasses.fields(RewardParams):
        value = getattr(concrete.reward, field.name)
        if value.shape != () or not np.isfinite(value) or value < 0:
            raise ValueError(
                f"PaperCheetahParams.reward.{field.name} must be a finite number "
                f">= 0, got {value!r}"
            )
    for name in ("shift_at", "shift_by", "success_speed"):
        value = getattr(concrete, name)
        if value.shape != () or np.isnan(value):
            raise ValueError(
                f"PaperCheetahParams.{name} must be a number, got {value!r}"
            )


@struct.dataclass
class PaperCheetahState:
    """What the environment carries between control steps.

    Attributes:
      walker: the simulator's state (float64).
      time: ``()`` int32 control steps since the reset.
      x_shift: ``()`` float64 sum of the shifts applied since the reset (m), so
        the unwrapped x of a joint is ``walker.pos[i, 0] - x_shift``.
      start_x: ``()`` float64 the trunk's x at the reset (m).
    """

    walker: WalkerState
    time: jax.Array
    x_shift: jax.Array
    start_x: jax.Array


def trunk_x(walker: WalkerState) -> jax.Array:
    """``½ (x₃ + x₄)``, the trunk's x (m)."""
    return 0.5 * (walker.pos[3, 0] + walker.pos[4, 0])


class PaperHalfCheetah(Environment[PaperCheetahState, PaperCheetahParams]):
    """The planar half-cheetah of Wawrzyński (2009), as dotRL simulates it.

    Observation ``[31]`` float64: dotRL's 31 state variables standardised as
    its networks see them (:mod:`~acerjax.envs.paper_cheetah.observation`).
    Action ``[6]`` in [−1, 1] for the joints 1, 2, 3, 6, 7, 8, added to the
    PD controller's output and clipped there with a penalty (so actions
    outside [−1, 1] are accepted, as in dotRL); the paper's ±30 range is the
    agent's side (``paper_half_cheetah_preset`` scales by 1/30). Reward:
    :mod:`~acerjax.envs.paper_cheetah.reward`. ``terminated`` on a bad state
    (a variable NaN/inf or beyond 10⁶): the step returns the previous
    observation and state, and the reward minus ``crush_penalty`` (the
    penalty alone if the reward is not finite). ``truncated`` after
    ``params.max_steps`` (500) steps. The start is deterministic (back paw
    at (0, 0.1), at rest); ``key`` is unused.

    ``info``: ``success`` (mean trunk speed since the reset >=
    ``params.success_speed``), ``speed`` and ``forward_speed`` (both the
    trunk's x velocity, m/s), ``distance`` (trunk's unwrapped x run since
    the reset), ``clip_penalty``, the physics' ``substeps``, ``halvings``,
    ``events``, ``solves`` (chain solves, the step's cost), ``capped`` (a
    loop of the step hit its cap: the step is not faithful) and
    ``bad_state``.

    Args:
      max_steps: the episode length of :attr:`default_params`.
      physics: ``"xla"`` (the port's
        :func:`~acerjax.envs.paper_cheetah.walker.control_step`, the
        reference) or ``"pallas"`` (the same control step fused into one
        GPU kernel per batch, :mod:`acerjax.kernels.paper_cheetah_step`; in
        Pallas interpret mode off a GPU; no derivatives). Same results to
        rounding; ``docs/paper_cheetah.md`` says when the kernel pays.

    Example (``step`` as for any environment; its first trace compiles the
    event-driven physics, about a minute on a CPU):

      >>> import jax
      >>> with jax.enable_x64(True):  # or jax.config.update("jax_enable_x64", True)
      ...     env = PaperHalfCheetah()
      ...     obs, state = jax.jit(env.reset)(jax.random.key(0), env.default_params)
      >>> obs.shape, obs.dtype, int(state.time), state.walker.pos.shape
      ((31,), dtype('float64'), 0, (10, 2))

    References:
      Wawrzyński (2009); Wawrzyński & Tanwani (2013), Section 6.2;
      dotRL ``HalfCheetah.cs``.
    """

    def __init__(self, max_steps: int = EPISODE_STEPS, physics: str = "xla"):
        if not isinstance(max_steps, int) or isinstance(max_steps, bool):
            raise ValueError(f"max_steps must be an int >= 1, got {max_steps!r}")
        if max_steps < 1:
            raise ValueError(f"max_steps must be an int >= 1, got {max_steps!r}")
        if physics not in PHYSICS:
            raise ValueError(f"physics must be one of {PHYSICS}, got {physics!r}")
        require_x64()
        self._max_steps = max_steps
        self.physics = physics
        if physics == "pallas":  # imported here: Pallas loads only when chosen
            from acerjax.kernels.paper_cheetah_step import control_step as step
        else:
            step = control_step
        self._control_step = step

    def __repr__(self) -> str:
        return (
            f"PaperHalfCheetah(max_steps={self._max_steps}, physics={self.physics!r})"
        )

    @property
    def default_params(self) -> PaperCheetahParams:
        """dotRL's settings, episodes of the constructor's ``max_steps``."""
        return PaperCheetahParams(max_steps=self._max_steps)

    @property
    def observation_size(self) -> int:
        """31: dotRL's state variables."""
        return OBSERVATION_SIZE

    @property
    def action_space(self) -> BoxActions:
        """Six actions in [−1, 1] (added to the PD controller's output)."""
        return BoxActions(ACTION_DIM, -1.0, 1.0)

    def reset(
        self, key: jax.Array, params: PaperCheetahParams
    ) -> tuple[jax.Array, PaperCheetahState]:
        """dotRL's ``StartEpisode``: back paw at (0, 0.1), nominal arcs, at rest.

        Returns:
          ``(obs [31] float64, state)`` with ``state.time == 0``.
        """
        del key  # deterministic start
        require_x64()
        validate_params(params)
        return self.reset_to(start_state())

    def reset_to(self, walker: WalkerState) -> tuple[jax.Array, PaperCheetahState]:
        """Start an episode from a given walker state (e.g. a recorded one)."""
        require_x64()
        state = PaperCheetahState(
            walker=walker,
            time=jnp.zeros((), jnp.int32),
            x_shift=jnp.zeros((), jnp.float64),
            start_x=trunk_x(walker),
        )
        return standardize(raw_observation(walker)), state

    def step(
        self,
        key: jax.Array,
        state: PaperCheetahState,
        action: jax.typing.ArrayLike,
        params: PaperCheetahParams,
    ) -> tuple[
        jax.Array, PaperCheetahState, jax.Array, jax.Array, jax.Array, dict[str, Any]
    ]:
        """One control step (``PerformAction``); see the class docstring."""
        del key  # deterministic
        require_x64()
        validate_params(params)
        action = jnp.asarray(self.action_space.check(action), jnp.float64)
        walker, physics = self._control_step(state.walker, action, params.control)
        raw = raw_observation(walker)
        ok = state_ok(raw)
        terms = reward_terms(walker, params.reward)
        reward = terms.total(physics.clip_penalty, ~ok)
        reward = jnp.where(jnp.isfinite(reward), reward, -terms.crush)
        # HalfCheetah.cs moves the walker after UpdateCurrentState: neither the
        # observation nor the reward (heights, velocities) sees the shift.
        shift = jnp.where(
            walker.pos[4, 0] > params.shift_at,
            jnp.asarray(params.shift_by, jnp.float64),
            jnp.zeros((), jnp.float64),
        )
        walker = translate(walker, shift)

        def keep(new, old):
            return jnp.where(ok, new, old)

        new_state = PaperCheetahState(
            walker=jax.tree.map(keep, walker, state.walker),
            time=state.time + 1,
            x_shift=keep(state.x_shift + shift, state.x_shift),
            start_x=state.start_x,
        )
        obs = keep(standardize(raw), standardize(raw_observation(state.walker)))
        distance = trunk_x(new_state.walker) - new_state.x_shift - state.start_x
        mean_speed = distance / (new_state.time * CONTROL_DT)
        terminated = ~ok
        truncated = (new_state.time >= params.max_steps) & ~terminated
        info = {
            "success": mean_speed >= params.success_speed,
            "speed": keep(terms.speed, jnp.zeros((), jnp.float64)),
            # The name both half-cheetahs give it (the CSV's forward_speed).
            "forward_speed": keep(terms.speed, jnp.zeros((), jnp.float64)),
            "distance": distance,
            "clip_penalty": physics.clip_penalty,
            "substeps": jnp.asarray(physics.substeps, jnp.int32),
            "halvings": jnp.asarray(physics.halvings, jnp.int32),
            "events": jnp.asarray(physics.events, jnp.int32),
            "solves": jnp.asarray(physics.solves, jnp.int32),
            "capped": jnp.asarray(physics.capped, bool),
            "bad_state": terminated,
        }
        return obs, new_state, reward, terminated, truncated, info
