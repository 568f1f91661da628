"""Planar geometry of dotRL's walker: AVector2D.AngleTo, arc wrapping, links, arcs.

Relative arcs are ``PrevLink.r.AngleTo(NextLink.r)`` of joints 1..8 (0 is
returned for the paws 0 and 9, which have none); link k joins joint k to k+1.
Operand order follows the C# so results agree to rounding.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from acerjax.envs.paper_cheetah import model

_TWO_PI = 2.0 * model.PI


def angle_to(a: jax.Array, b: jax.Array) -> jax.Array:
    """AVector2D.AngleTo: signed angle from ``a`` to ``b``, ``[..., 2]`` → ``[...]``.

    Picks asin or acos by the quadrant as the C# does (AVector2D.cs:113-149),
    which decides the rounding of the result.
    """
    return angle_to_xy(a[..., 0], a[..., 1], b[..., 0], b[..., 1])


def angle_to_xy(ax, ay, bx, by):
    """:func:`angle_to` on the components (any equal shapes), same arithmetic.

    The fused control step calls it on lane vectors, where the last axis
    cannot be split.
    """
    l_prod = jnp.sqrt((ax * ax + ay * ay) * (bx * bx + by * by))
    sin = (ax * by - ay * bx) / l_prod
    cos = (ax * bx + ay * by) / l_prod
    acos = jnp.arccos(jnp.clip(cos, -1.0, 1.0))
    asin = jnp.arcsin(jnp.clip(sin, -1.0, 1.0))
    return jnp.where(
        sin >= 0.7,
        acos,
        jnp.where(
            cos >= 0.7,
            asin,
            jnp.where(
                sin <= -0.7,
                -acos,
                jnp.where(sin < 0, -model.PI - asin, model.PI - asin),
            ),
        ),
    )


def standardized_arc(arc: jax.Array) -> jax.Array:
    """StandarizedArc / NormalizedArc: wraps into [-π, π] by whole turns.

    The C# ``while`` loops; two turns each way cover every arc the walker
    produces (differences of two angles minus a nominal arc, |arc| < 3π).
    """
    for _ in range(2):
        arc = jnp.where(arc > model.PI, arc - _TWO_PI, arc)
    for _ in range(2):
        arc = jnp.where(arc < -model.PI, arc + _TWO_PI, arc)
    return arc


def links(pos: jax.Array) -> tuple[jax.Array, jax.Array]:
    """``[10, 2]`` positions → link directions r and normals L, each ``[9, 2]``.

    ``PostCalculate``: ``r = rl / |rl|``, ``L = TurnedLeft(rl) / |rl|^2``.
    """
    rl = pos[1:] - pos[:-1]
    lsq = rl[:, 0] * rl[:, 0] + rl[:, 1] * rl[:, 1]
    length = jnp.sqrt(lsq)
    r = rl / length[:, None]
    big_l = jnp.stack([-rl[:, 1] / lsq, rl[:, 0] / lsq], axis=-1)
    return r, big_l


def dot(a: jax.Array, b: jax.Array) -> jax.Array:
    """``[..., 2]`` · ``[..., 2]`` → ``[...]``, as AVector2D ``*``: x x' + y y'."""
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1]


def joint_arcs(pos: jax.Array) -> jax.Array:
    """``[10]`` relative arcs ``r_{j-1}.AngleTo(r_j)`` (AJoint.GetArc), 0 at 0 and 9."""
    r, _ = links(pos)
    inner = angle_to(r[:-1], r[1:])
    return jnp.concatenate(
        [jnp.zeros(1, inner.dtype), inner, jnp.zeros(1, inner.dtype)]
    )


def _arc_rates(pos: jax.Array, x: jax.Array) -> jax.Array:
    # AJoint.GetArcVelocity / GetArcAcceleration:
    # (x_{j+1} - x_j)·L_j - (x_j - x_{j-1})·L_{j-1}.
    _, big_l = links(pos)
    dx = x[1:] - x[:-1]
    per_link = dot(dx, big_l)
    inner = per_link[1:] - per_link[:-1]
    return jnp.concatenate(
        [jnp.zeros(1, inner.dtype), inner, jnp.zeros(1, inner.dtype)]
    )


def joint_arc_velocities(pos: jax.Array, vel: jax.Array) -> jax.Array:
    """``[10]`` relative arc velocities (AJoint.GetArcVelocity); 0 at the paws."""
    return _arc_rates(pos, vel)


def joint_arc_accelerations(pos: jax.Array, acc: jax.Array) -> jax.Array:
    """``[10]`` relative arc accelerations (AJoint.GetArcAcceleration), 0 at 0 and 9."""
    return _arc_rates(pos, acc)
