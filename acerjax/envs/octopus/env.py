"""``OctopusArm``: the point-reaching octopus-arm task as a gymnax-style environment."""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
from flax import struct
from jax import lax

from acerjax.envs.base import BoxActions, DiscreteActions, Environment
from acerjax.envs.octopus import constants
from acerjax.envs.octopus.observation import MODES, observe
from acerjax.envs.octopus.physics import physics_step
from acerjax.envs.octopus.structs import (
    OctopusParams,
    OctopusState,
    validate_params,
)
from acerjax.envs.octopus.task import point_reward, sample_goal, tip_distance, touches

ACTION_MODES = ("discrete", "continuous")
PHYSICS = ("xla", "pallas")


@struct.dataclass
class StartTable:
    """Start poses reachable by the reset perturbation.

    ``positions[a, n − 1]`` / ``velocities[a, n − 1]`` (``[A, N, 22, 2]``) are
    the arm after holding start action ``a`` (row ``params.start_actions[a]`` of
    the action table) for ``n`` control steps from the default pose.
    """

    positions: jax.Array
    velocities: jax.Array


def _float_dtype(params: OctopusParams):
    """Compute dtype of the task: that of the float params (default float if Python)."""
    return jnp.asarray(params.pressure).dtype


class OctopusArm(Environment[OctopusState, OctopusParams]):
    """Octopus arm reaching a point goal (Wawrzyński & Tanwani 2013, §6.1).

    A planar arm of 10 compartments (22 nodes, 30 muscles) simulated as in the
    ICML'06 octopus benchmark; one control step = 25 RK4 substeps of h = 0.2
    with the activations held. Each episode samples a goal with r_g ∈ (7.5, 9.5),
    φ_g ∈ (−π/4, π/4) and starts from the default pose bent by Action 1 or
    Action 2 held for a uniform 1…100 steps. Reward (19):
    ``r_t = d_t − d_{t+1} − 1``, or ``d_t`` when the goal is touched (goal
    strictly inside the last compartment), which terminates; the episode is
    truncated after 500 steps. A step that produces any non-finite value returns
    reward −10, ``terminated``, the previous observation and the previous state.

    Args:
      actions: ``"discrete"`` (int32 index into ``params.action_table``, 6
        actions, docs/octopus_arm.md §7) or ``"continuous"`` (``[30]``
        activations, clamped to [0, 1]). ``step`` checks actions with
        ``action_space.check``: a wrong dtype or shape, or a concrete index
        outside [0, 6), raises an error naming the space; under ``jit`` an
        index outside [0, 6) is clipped to the nearest action and a non-finite
        activation ends the episode as a non-finite step does.
      observation: ``"paper"`` (Table 1 of the paper) or ``"dotrl"`` (the C#
        port's variables, docs/octopus_arm.md §6.2; see
        :mod:`acerjax.envs.octopus.observation`).

    Example:
      >>> import jax
      >>> from acerjax.envs.octopus import OctopusArm
      >>> env = OctopusArm()
      >>> params = env.default_params
      >>> obs, state = env.reset(jax.random.key(0), params)
      >>> obs, state, reward, terminated, truncated, info = env.step(
      ...     jax.random.key(1), state, 2, params)
      >>> obs.shape, bool(info["success"])
      ((12,), False)

    References:
      Wawrzyński & Tanwani (2013), §6.1, Table 1, eq. (19);
      ``docs/octopus_arm.md``.
    """

    def __init__(
        self,
        actions: str = "discrete",
        observation: str = "paper",
        physics: str = "xla",
    ):
        if actions not in ACTION_MODES:
            raise ValueError(f"actions must be one of {ACTION_MODES}, got {actions!r}")
        if observation not in MODES:
            raise ValueError(f"observation must be one of {MODES}, got {observation!r}")
        if physics not in PHYSICS:
            raise ValueError(f"physics must be one of {PHYSICS}, got {physics!r}")
        self.actions = actions
        self.observation = observation
        self.physics = physics
        if physics == "pallas":  # imported here: Pallas loads only when chosen
            from acerjax.kernels.octopus_step import octopus_step as step
        else:
            step = physics_step
        self._physics_step = step

    def __repr__(self) -> str:
        return (
            f"OctopusArm(actions={self.actions!r}, observation={self.observation!r}, "
            f"physics={self.physics!r})"
        )

    @property
    def default_params(self) -> OctopusParams:
        return OctopusParams()

    @property
    def observation_size(self) -> int:
        return constants.OBSERVATION_SIZE

    @property
    def action_space(self) -> DiscreteActions | BoxActions:
        if self.actions == "discrete":
            return DiscreteActions(constants.N_DISCRETE_ACTIONS)
        return BoxActions(constants.ACTION_DIM, 0.0, 1.0)

    # -- reset ---------------------------------------------------------------

    def start_table(self, params: OctopusParams) -> StartTable:
        """Arm states after holding each start action for 1…N steps (N static).

        Depends on ``params`` only, so under ``vmap(reset, in_axes=(0, None))``
        it is computed once for the whole batch; a learner that resets often can
        also compute it once and call :meth:`reset_from_table`.
        """
        validate_params(params)
        dtype = _float_dtype(params)
        n_steps = params.perturb_max_steps
        rows = jnp.asarray(params.start_actions, jnp.int32)
        activations = jnp.asarray(params.action_table, dtype)[rows]  # [A, 30]
        pos0 = jnp.asarray(constants.INITIAL_POSITIONS, dtype)
        pos0 = jnp.broadcast_to(pos0, (len(params.start_actions),) + pos0.shape)
        step = jax.vmap(self._physics_step, in_axes=(None, 0, 0, 0))

        def perturb_step(carry, _):
            pos, vel = step(params, *carry, activations)
            return (pos, vel), (pos, vel)

        _, (pos, vel) = lax.scan(
            perturb_step, (pos0, jnp.zeros_like(pos0)), None, length=n_steps
        )
        return StartTable(jnp.swapaxes(pos, 0, 1), jnp.swapaxes(vel, 0, 1))

    def reset_from_table(
        self, key: jax.Array, params: OctopusParams, table: StartTable
    ) -> tuple[jax.Array, OctopusState]:
        """``reset`` with a precomputed :meth:`start_table` (same result, cheap)."""
        validate_params(params)
        dtype = _float_dtype(params)
        key_goal, key_action, key_steps = jax.random.split(key, 3)
        goal = sample_goal(key_goal, params, dtype)
        if params.perturb_max_steps > 0:
            action = jax.random.randint(key_action, (), 0, len(params.start_actions))
            n = jax.random.randint(
                key_steps, (), params.perturb_min_steps, params.perturb_max_steps + 1
            )
            positions = table.positions[action, n - 1]
            velocities = table.velocities[action, n - 1]
        else:
            positions = jnp.asarray(constants.INITIAL_POSITIONS, dtype)
            velocities = jnp.zeros_like(positions)
        return self.reset_to(params, goal, positions, velocities)

    def reset_cache(self, params: OctopusParams) -> StartTable:
        """The start table (the auto-reset wrapper computes it once)."""
        return self.start_table(params)

    def reset_with_cache(
        self, key: jax.Array, params: OctopusParams, cache: StartTable
    ) -> tuple[jax.Array, OctopusState]:
        """:meth:`reset` from a precomputed :meth:`start_table`."""
        return self.reset_from_table(key, params, cache)

    def reset(
        self, key: jax.Array, params: OctopusParams
    ) -> tuple[jax.Array, OctopusState]:
        """New goal; default pose bent by a random start action for 1…100 steps."""
        return self.reset_from_table(key, params, self.start_table(params))

    def reset_to(
        self,
        params: OctopusParams,
        goal: jax.typing.ArrayLike,
        positions: jax.typing.ArrayLike | None = None,
        velocities: jax.typing.ArrayLike | None = None,
    ) -> tuple[jax.Array, OctopusState]:
        """Start an episode from a given goal and arm state (default pose, at rest).

        Returns:
          ``(obs, state)`` with d_0 = tip–goal distance of that state.
        """
        dtype = _float_dtype(params)
        if positions is None:
            positions = constants.INITIAL_POSITIONS
        positions = jnp.asarray(positions, dtype)
        if velocities is None:
            velocities = jnp.zeros_like(positions)
        velocities = jnp.asarray(velocities, dtype)
        goal = jnp.asarray(goal, dtype)
        obs = observe(positions, velocities, goal, self.observation)
        state = OctopusState(
            positions=positions,
            velocities=velocities,
            goal=goal,
            distance=tip_distance(positions, goal),
            observation=obs,
            time=jnp.zeros((), jnp.int32),
        )
        return obs, state

    # -- step ----------------------------------------------------------------

    def activations(self, action: jax.typing.ArrayLike, params: OctopusParams):
        """The 30 muscle activations an action stands for (before clamping).

        The action is checked by ``self.action_space.check`` (dtype, shape;
        range when concrete; a traced discrete index outside [0, 6) is clipped
        to the nearest action).
        """
        validate_params(params)
        action = self.action_space.check(action)
        if self.actions == "discrete":
            if jnp.shape(params.action_table)[0] != constants.N_DISCRETE_ACTIONS:
                raise ValueError(
                    "OctopusParams.action_table: the discrete action space has "
                    f"{constants.N_DISCRETE_ACTIONS} actions, the table has "
                    f"{jnp.shape(params.action_table)[0]} rows"
                )
            return jnp.asarray(params.action_table)[action]
        return action

    def step(
        self,
        key: jax.Array,
        state: OctopusState,
        action: jax.typing.ArrayLike,
        params: OctopusParams,
    ) -> tuple[
        jax.Array, OctopusState, jax.Array, jax.Array, jax.Array, dict[str, Any]
    ]:
        """One control step; see the class docstring for reward and termination."""
        del key  # deterministic
        dtype = state.positions.dtype
        activations = self.activations(action, params).astype(dtype)
        positions, velocities = self._physics_step(
            params, state.positions, state.velocities, activations
        )
        new_distance = tip_distance(positions, state.goal)
        touched = touches(positions, state.goal)
        reward, distance = point_reward(params, state.distance, new_distance, touched)
        obs = observe(positions, velocities, state.goal, self.observation)

        finite = (
            jnp.all(jnp.isfinite(positions))
            & jnp.all(jnp.isfinite(velocities))
            & jnp.all(jnp.isfinite(obs))
            & jnp.isfinite(reward)
        )

        def keep(new, old):
            return jnp.where(finite, new, old)

        time = state.time + 1
        new_state = OctopusState(
            positions=keep(positions, state.positions),
            velocities=keep(velocities, state.velocities),
            goal=state.goal,
            distance=keep(distance, state.distance),
            observation=keep(obs, state.observation),
            time=time,
        )
        reward = keep(reward, jnp.asarray(params.failure_reward, dtype))
        success = touched & finite
        terminated = success | ~finite
        truncated = (time >= params.max_steps) & ~terminated
        info = {
            "success": success,
            "distance": keep(new_distance, state.distance),
            "nonfinite": ~finite,
        }
        return new_state.observation, new_state, reward, terminated, truncated, info
