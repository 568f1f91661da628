"""Parameter and state pytrees of the octopus arm (``flax.struct`` dataclasses)."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
from flax import struct

from acerjax.envs.octopus import constants


def _default_action_table() -> jax.Array:
    return jnp.asarray(constants.action_table_p2())


@struct.dataclass
class OctopusParams:
    """Everything about the octopus arm that may vary between learners.

    Numeric fields are pytree leaves (``vmap`` can sweep them); the scalar
    defaults are Python floats so they take the dtype of the computation
    (float64 under x64, float32 otherwise) without a lossy round trip through
    float32. Fields marked static (loop lengths, the integration step) are part
    of the tree structure. Derived constants (muscle coefficients κ_A = ½ μ_A w²/L0
    …) are computed inside the physics, never stored here.

    Defaults: dotRL / ICML'06 settings (docs/octopus_arm.md §3), point task of
    Wawrzyński & Tanwani (2013) §6.1 (goal ``r_g ∈ (7.5, 9.5)``, ``φ_g ∈ (−π/4, π/4)``,
    500-step episodes), discrete action table of docs/octopus_arm.md §7.
    """

    # Physics (docs/octopus_arm.md §3).
    friction_tangential: float = 0.2
    friction_perpendicular: float = 1.0
    pressure: float = 10.0
    gravity: float = 0.01
    surface_level: float = 12.0
    muscle_active: float = 0.1
    muscle_passive: float = 0.05
    muscle_min_length: float = 0.4
    muscle_damping: float = -0.3
    repulsion_constant: float = 0.04
    repulsion_power: float = 2.3
    repulsion_threshold: float = 0.7
    # Point task (paper §6.1, eq. 19; docs/octopus_arm.md §5).
    goal_radius_min: float = 7.5
    goal_radius_max: float = 9.5
    goal_angle_min: float = -math.pi / 4
    goal_angle_max: float = math.pi / 4
    step_cost: float = 1.0
    terminal_reward: float = 0.0
    failure_reward: float = -10.0
    max_steps: int = 500
    # Discrete actions: row i = activations [30] of action i (docs/octopus_arm.md §7).
    action_table: jax.Array = struct.field(default_factory=_default_action_table)
    # Static structure: integration (docs/octopus_arm.md §4) and the start perturbation
    # (rows ``start_actions`` of the action table held for a uniform number of
    # steps in [perturb_min_steps, perturb_max_steps]; max 0 disables it).
    # substep_unroll None = 1 on CPU (compile time), 5 on accelerators (each
    # loop iteration costs a device synchronisation there).
    dt: float = struct.field(pytree_node=False, default=0.2)
    n_substeps: int = struct.field(pytree_node=False, default=25)
    substep_unroll: int | None = struct.field(pytree_node=False, default=None)
    perturb_min_steps: int = struct.field(pytree_node=False, default=1)
    perturb_max_steps: int = struct.field(pytree_node=False, default=100)
    start_actions: tuple[int, ...] = struct.field(pytree_node=False, default=(0, 1))


def validate_params(params: OctopusParams) -> None:
    """Check the static fields and shapes; ``ValueError`` naming the field.

    Runs at trace time (only static values and shapes are inspected).
    """

    def fail(field: str, why: str):
        raise ValueError(f"OctopusParams.{field}: {why}")

    if not (isinstance(params.n_substeps, int) and params.n_substeps >= 1):
        fail("n_substeps", f"must be an int ≥ 1, got {params.n_substeps!r}")
    if not params.dt > 0:
        fail("dt", f"must be > 0, got {params.dt!r}")
    if params.substep_unroll is not None and not (
        isinstance(params.substep_unroll, int) and params.substep_unroll >= 1
    ):
        fail(
            "substep_unroll",
            f"must be None or an int ≥ 1, got {params.substep_unroll!r}",
        )
    if params.perturb_max_steps < 0:
        fail("perturb_max_steps", f"must be ≥ 0, got {params.perturb_max_steps}")
    if params.perturb_max_steps > 0 and not (
        1 <= params.perturb_min_steps <= params.perturb_max_steps
    ):
        fail(
            "perturb_min_steps",
            f"must be in [1, perturb_max_steps={params.perturb_max_steps}], "
            f"got {params.perturb_min_steps}",
        )
    shape = jnp.shape(params.action_table)
    if len(shape) != 2 or shape[1] != constants.ACTION_DIM:
        fail(
            "action_table", f"must have shape [n, {constants.ACTION_DIM}], got {shape}"
        )
    if not params.start_actions or not all(
        isinstance(a, int) and 0 <= a < shape[0] for a in params.start_actions
    ):
        fail(
            "start_actions",
            f"must be a non-empty tuple of rows of action_table (0…{shape[0] - 1}), "
            f"got {params.start_actions!r}",
        )


@struct.dataclass
class OctopusState:
    """Dynamic state of one episode.

    Attributes:
      positions: ``[22, 2]`` node positions, order U0…U10, L0…L10.
      velocities: ``[22, 2]`` node velocities (base rows are 0).
      goal: ``[2]`` goal point.
      distance: ``()`` d_t, the tip–goal distance the next reward refers to
        (0 after a touch, as in the dotRL tracker).
      observation: ``[12]`` the last observation returned (given back again
        when a step fails numerically).
      time: ``()`` int32 control steps taken in this episode.
    """

    positions: jax.Array
    velocities: jax.Array
    goal: jax.Array
    distance: jax.Array
    observation: jax.Array
    time: jax.Array
