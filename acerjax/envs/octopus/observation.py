"""The 12-variable observation of Wawrzyński & Tanwani (2013), Table 1.

Three frames localise the arm relative to the goal G = r_g (cos φ_g, sin φ_g):
P_1, P_2, P_3 are mass-weighted centroids of groups of nodes (the 1e100 base
pair is never included); ``r_f = |P_f|`` and ``φ_f − φ_g`` is the signed angle
from G to P_f in (−π, π].

``mode="paper"`` (default), in the paper's order:

    s0 = (r_g − 10)/3      s4 = ṙ_1 / 0.01        s8  = (r_3 − r_g)/3
    s1 = φ_g               s5 = φ̇_1 / 0.01        s9  = φ_3 − φ_g
    s2 = (r_1 − r_g)/3     s6 = (r_2 − r_g)/3     s10 = sign(r_3 − r_g)
    s3 = φ_1 − φ_g         s7 = φ_2 − φ_g         s11 = sign(φ_3 − φ_g)

with frame 1 = all 20 non-base nodes, frame 2 = the nodes of the last 5
compartments (pairs 5…10), frame 3 = the last compartment (pairs 9, 10); the
frame-1 velocity is the mass-weighted V = Σ m v / Σ m, ṙ_1 = V·P̂_1 and
φ̇_1 = (P_1 × V)/|P_1|² (an angular rate, per simulator time unit).

``mode="dotrl"`` reproduces the dotRL C# port (docs/octopus_arm.md §6.2) as its
networks see it, ``(s − mean)/std``, in the C# index order: [r_g, φ_g, v_rad, v_tan,
r_1 − r_g, φ_1 − φ_g, r_2 − r_g, φ_2 − φ_g, r_3 − r_g, φ_3 − φ_g, signs]; its
frame 2 is pairs 4…10 (the last 6 compartments), its velocity Σ v / Σ m (the
port's bug), v_rad = V·P̂_1, v_tan = (P̂_1 × V) (a linear speed), both 0 when
|V| < 1e-7.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from acerjax.envs.octopus import constants

MODES = ("paper", "dotrl")

# Frame weights [3, 2, 11] (mass of each node in the frame, 0 outside).
_PAPER_FRAMES = np.stack([constants.frame_weights(i) for i in (1, 5, 9)])
_DOTRL_FRAMES = np.stack([constants.frame_weights(i) for i in (1, 4, 9)])
# dotRL's frame-1 velocity: unweighted sum over the 20 free nodes / total mass.
_DOTRL_VELOCITY_WEIGHTS = constants.FREE_MASK / constants.frame_weights(1).sum()


def _angle_to(ax, ay, bx, by):
    """Signed angle from a to b, counter-clockwise positive, in (−π, π]."""
    return jnp.arctan2(ax * by - ay * bx, ax * bx + ay * by)


def observe(
    positions: jax.Array, velocities: jax.Array, goal: jax.Array, mode: str = "paper"
) -> jax.Array:
    """The normalised 12-variable observation (paper Table 1 / dotRL, see module).

    Args:
      positions: ``[22, 2]`` node positions (order U0…U10, L0…L10).
      velocities: ``[22, 2]`` node velocities.
      goal: ``[2]`` goal point.
      mode: ``"paper"`` or ``"dotrl"``.

    Returns:
      ``[12]`` observation in the dtype of ``positions``.
    """
    if mode not in MODES:
        raise ValueError(f"observation mode must be one of {MODES}, got {mode!r}")
    dtype = positions.dtype
    pos = positions.reshape(2, constants.N_PAIRS, 2)
    vel = velocities.reshape(2, constants.N_PAIRS, 2)
    frames = jnp.asarray(_PAPER_FRAMES if mode == "paper" else _DOTRL_FRAMES, dtype)
    # Centroids [3, 2]: Σ m x / Σ m per frame. (Sums, not einsum: a dot could
    # run at reduced TF32 precision on GPUs.)
    centroids = jnp.sum(frames[..., None] * pos, axis=(1, 2))
    centroids = centroids / frames.sum((1, 2))[:, None]
    gx, gy = goal[0], goal[1]
    r_g = jnp.sqrt(gx * gx + gy * gy)
    phi_g = jnp.arctan2(gy, gx)
    cx, cy = centroids[:, 0], centroids[:, 1]
    r_f = jnp.sqrt(cx * cx + cy * cy)
    dr = r_f - r_g  # [3]
    dphi = _angle_to(gx, gy, cx, cy)  # [3]
    p1x, p1y, r1 = cx[0], cy[0], r_f[0]

    if mode == "paper":
        w = frames[0]
        v = jnp.sum(w[..., None] * vel, axis=(0, 1)) / w.sum()
        r_dot = (p1x * v[0] + p1y * v[1]) / r1
        phi_dot = (p1x * v[1] - p1y * v[0]) / (r1 * r1)
        obs = [
            (r_g - 10.0) / 3.0, phi_g, dr[0] / 3.0, dphi[0],
            r_dot / 0.01, phi_dot / 0.01, dr[1] / 3.0, dphi[1],
            dr[2] / 3.0, dphi[2], jnp.sign(dr[2]), jnp.sign(dphi[2]),
        ]  # fmt: skip
    else:
        w = jnp.asarray(_DOTRL_VELOCITY_WEIGHTS, dtype)
        v = jnp.sum(w[..., None] * vel, axis=(0, 1))
        moving = jnp.sqrt(v[0] * v[0] + v[1] * v[1]) >= 1e-7
        v_rad = jnp.where(moving, (p1x * v[0] + p1y * v[1]) / r1, 0.0)
        v_tan = jnp.where(moving, (p1x * v[1] - p1y * v[0]) / r1, 0.0)
        obs = [
            (r_g - 10.0) / 3.0, phi_g, v_rad / 0.01, v_tan / 0.01,
            dr[0] / 3.0, dphi[0], dr[1] / 3.0, dphi[1],
            dr[2] / 3.0, dphi[2], jnp.sign(dr[2]), jnp.sign(dphi[2]),
        ]  # fmt: skip
    return jnp.stack([jnp.asarray(o, dtype) for o in obs])
