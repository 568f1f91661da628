"""The 31 state variables of dotRL's half-cheetah and its networks' standardisation.

:func:`raw_observation` is ``HalfCheetah.cs`` ``UpdateCurrentState``, an exact
function of the walker state (joints 0 and 9 are the back and front paws, 3
and 4 the ends of the trunk):

    s0  = y₀            s5 = v_y,3            s10–12 = r_x, r_y, ω of link 0
    s1  = v_y,0         s6 = v_y,4            s13–30 = the same for the links
    s2  = [0 standing]  s7 = y₉                        starting at joints
    s3  = ½(y₃ + y₄)    s8 = v_y,9                     1, 2, 3, 6, 7, 8
    s4  = ½(v_x,3 + v_x,4)  s9 = [9 standing]

with ``r`` the unit vector along a link and ``ω`` its angular velocity
(:func:`~acerjax.envs.paper_cheetah.walker.link_directions`,
:func:`~acerjax.envs.paper_cheetah.walker.link_arc_velocities`).

dotRL's networks standardise their inputs, ``(s − OBS_MEAN) / OBS_STD``, with
the averages and deviations of ``HalfCheetah.cs`` ``GetEnvironmentDescription``
(``MLPerceptron.SetInputDescription``); :func:`standardize` applies them, so
an acerjax network sees what the paper's networks saw.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from acerjax.envs.paper_cheetah.walker import (
    WalkerState,
    link_arc_velocities,
    link_directions,
)

OBSERVATION_SIZE = 31
# The links whose r and ω follow link 0: those starting at the actuated
# joints p = [1, 2, 3, 6, 7, 8] (HalfCheetah.cs UpdateCurrentState).
OBSERVED_LINKS = (0, 1, 2, 3, 6, 7, 8)

NAMES = (
    "joint0.y",
    "joint0.vy",
    "joint0.is_standing",
    "trunk.y",
    "trunk.vx",
    "joint3.vy",
    "joint4.vy",
    "joint9.y",
    "joint9.vy",
    "joint9.is_standing",
) + tuple(f"link{k}.{name}" for k in OBSERVED_LINKS for name in ("r.x", "r.y", "omega"))

# HalfCheetah.cs GetEnvironmentDescription: average and standardDeviation.
OBS_MEAN = np.array([0.1, 0, 0.5, 0.6, 1, 0, 0, 0.1, 0, 0.5] + [0.0] * 21)
OBS_STD = np.array([0.1, 1, 0.5, 0.2, 2, 0.7, 0.7, 0.1, 1, 0.5] + [0.7, 0.7, 6] * 7)

# IsStateOK: a state variable beyond this (or NaN/inf) ends the episode.
STATE_BOUND = 1e6


def raw_observation(state: WalkerState) -> jax.Array:
    """The 31 variables of ``UpdateCurrentState`` (module docstring).

    Args:
      state: the walker (``pos``, ``vel`` ``[10, 2]``, ``is_standing`` ``[10]``).

    Returns:
      ``[31]`` in the dtype of ``state.pos``.
    """
    pos, vel = state.pos, state.vel
    dtype = pos.dtype
    standing = state.is_standing.astype(dtype)
    r = link_directions(state)  # [9, 2]
    omega = link_arc_velocities(state)  # [9]
    links = jnp.asarray(OBSERVED_LINKS)
    per_link = jnp.stack([r[links, 0], r[links, 1], omega[links]], axis=-1)
    head = jnp.stack(
        [
            pos[0, 1],
            vel[0, 1],
            standing[0],
            0.5 * (pos[3, 1] + pos[4, 1]),
            0.5 * (vel[3, 0] + vel[4, 0]),
            vel[3, 1],
            vel[4, 1],
            pos[9, 1],
            vel[9, 1],
            standing[9],
        ]
    )
    return jnp.concatenate([head, per_link.reshape(-1)])


def standardize(raw: jax.Array) -> jax.Array:
    """``(s − OBS_MEAN) / OBS_STD`` (``[..., 31]``), dotRL's network input."""
    dtype = raw.dtype
    return (raw - jnp.asarray(OBS_MEAN, dtype)) / jnp.asarray(OBS_STD, dtype)


def state_ok(raw: jax.Array) -> jax.Array:
    """``IsStateOK``: every variable finite with ``|s| <= 1e6`` (``()`` bool)."""
    return jnp.all(jnp.isfinite(raw) & (jnp.abs(raw) <= STATE_BOUND))
