"""The point-reaching task: goal sampling, touch test, reward (paper §6.1, eq. 19)."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from acerjax.envs.octopus import constants
from acerjax.envs.octopus.structs import OctopusParams

# Vertices [d, dt, tv, v] = [U9, U10, L10, L9] of the last compartment.
_LAST = constants.COMPARTMENTS[-1]


def sample_goal(key: jax.Array, params: OctopusParams, dtype=None) -> jax.Array:
    """Goal ``r_g (cos φ_g, sin φ_g)``, r_g ~ U(r_min, r_max), φ_g ~ U(φ_min, φ_max).

    As in the dotRL tracker, the radius (not the area) is uniform. Defaults:
    r_g ∈ (7.5, 9.5), φ_g ∈ (−π/4, π/4) (paper §6.1).
    """
    dtype = jnp.result_type(float) if dtype is None else dtype
    key_r, key_phi = jax.random.split(key)
    r = jax.random.uniform(
        key_r,
        (),
        dtype,
        jnp.asarray(params.goal_radius_min, dtype),
        jnp.asarray(params.goal_radius_max, dtype),
    )
    phi = jax.random.uniform(
        key_phi,
        (),
        dtype,
        jnp.asarray(params.goal_angle_min, dtype),
        jnp.asarray(params.goal_angle_max, dtype),
    )
    return jnp.stack([r * jnp.cos(phi), r * jnp.sin(phi)])


def tip_point(positions: jax.Array) -> jax.Array:
    """Unweighted mean of the last compartment's 4 vertices (the reward's "tip")."""
    return jnp.mean(positions[_LAST], axis=0)


def tip_distance(positions: jax.Array, goal: jax.Array) -> jax.Array:
    """Euclidean distance d from the tip point to the goal."""
    delta = goal - tip_point(positions)
    return jnp.sqrt(jnp.sum(delta * delta))


def touches(positions: jax.Array, goal: jax.Array) -> jax.Array:
    """Whether the goal lies strictly inside the last compartment (octopus_arm.md §5.3).

    The goal must be strictly right of every directed edge a→b of the cycle
    d→dt→tv→v→d: ``(g − x_a) × (x_b − x_a) > 0`` for all four edges (open
    half-planes, so a goal on an edge does not count; exact for convex
    quadrilaterals). Other compartments never count.
    """
    verts = positions[_LAST]  # [4, 2]
    a, b = verts, jnp.roll(verts, -1, axis=0)
    g, e = goal[None, :] - a, b - a
    cross = g[:, 0] * e[:, 1] - g[:, 1] * e[:, 0]
    return jnp.all(cross > 0)


def point_reward(
    params: OctopusParams, distance: jax.Array, new_distance: jax.Array, touched
) -> tuple[jax.Array, jax.Array]:
    """Reward (19) and the tracked distance after the step.

    ``r = d_t − d_{t+1} − 1`` if the goal is not reached, ``r = d_t`` (plus
    ``terminal_reward``, 0) if it is; the tracked distance then becomes 0.

    Returns:
      ``(reward, distance_after)``.
    """
    dtype = distance.dtype
    step_cost = jnp.asarray(params.step_cost, dtype)
    terminal_reward = jnp.asarray(params.terminal_reward, dtype)
    reward = jnp.where(
        touched, distance + terminal_reward, distance - new_distance - step_cost
    )
    return reward, jnp.where(touched, jnp.zeros_like(new_distance), new_distance)
