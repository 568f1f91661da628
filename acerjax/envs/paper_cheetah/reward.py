"""The reward of dotRL's half-cheetah (``HalfCheetah.cs`` ``PerformAction``).

Per control step, from the walker state after it (``v``, ``y`` of joint i
written ``v_i``, ``y_i``; joints 0 and 9 are the paws, 3 and 4 the trunk):

    r = clip_penalty                        −Σ_substeps 0.05 |clip(u) − u| dt/0.02
      + speed                               speed = ½ (v_x,3 + v_x,4)
      − overload_penalty Σ_{i∈p} min(|τ_i|, max_tau)     τ_i ≠ 0 only at an arc limit
      + (max(back, front) − 1)(1 − S(speed))
      + face_fall_penalty (S(speed) − 1) [face fall] (−v_y,6 + v_x,6 − v_x,9)
      + touch_penalty Σ_{(i, k) ∈ {(1, 9), (2, 5), (5, 2)}} (S(k y_i) − 1)
      − crush_penalty [the state is bad]

with ``back = max(min(trunk_weight v_y,3, feet_weight), feet_weight S(½[0 not
standing] + 5 y_0))``, ``front`` the same with joints 4 and 9, and ``S`` the
piecewise-quadratic :func:`soft_step`. The terms are added in the C# order,
so the sum is bit-equal to dotRL's (``tests/envs/paper_cheetah``).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from flax import struct

from acerjax.envs.paper_cheetah.walker import WalkerState

# The actuated joints p (HalfCheetah.cs: the joints 1..8 not always stiff).
ACTUATED = (1, 2, 3, 6, 7, 8)
# (joint, slope) of the touch penalties: joints 1, 2 and 5 pay when near the
# ground (HalfCheetah.cs: SoftStep01(X.y * 9), (X.y * 5), (X.y * 2)).
_TOUCH = ((1, 9.0), (2, 5.0), (5, 2.0))


@struct.dataclass
class RewardParams:
    """The reward's weights (dotRL's defaults, ``Examples/ActorCritic-HalfCheetah.et``).

    Attributes:
      overload_penalty: weight of the joint-limit torques (0.1).
      touch_penalty: weight of joints 1, 2, 5 near the ground (1).
      face_fall_penalty: weight of the face-fall term (0: off, as in dotRL).
      trunk_weight: scale of the trunk's vertical speed in back/front (1).
      feet_weight: cap and weight of the paws' terms in back/front (1).
      max_tau: cap of each joint-limit torque in the overload term (50 N·m).
      crush_penalty: subtracted on a bad state (3).
    """

    overload_penalty: jax.Array | float = 0.1
    touch_penalty: jax.Array | float = 1.0
    face_fall_penalty: jax.Array | float = 0.0
    trunk_weight: jax.Array | float = 1.0
    feet_weight: jax.Array | float = 1.0
    max_tau: jax.Array | float = 50.0
    crush_penalty: jax.Array | float = 3.0


class RewardTerms(NamedTuple):
    """The reward's terms (each ``()``, float64), without the sub-step clip penalty.

    ``total(clip_penalty, bad)`` adds them in dotRL's order.
    """

    speed: jax.Array  # ½ (v_x,3 + v_x,4), m/s
    overload: jax.Array  # −overload_penalty Σ min(|τ|, max_tau)
    posture: jax.Array  # (max(back, front) − 1)(1 − S(speed))
    face_fall: jax.Array
    touch: tuple[jax.Array, jax.Array, jax.Array]  # joints 1, 2, 5
    crush: jax.Array  # crush_penalty (subtracted on a bad state)

    def total(self, clip_penalty: jax.Array, bad: jax.Array) -> jax.Array:
        """The step's reward: C#'s ``reward`` accumulated term by term.

        Args:
          clip_penalty: ``()`` the physics' sub-step clip penalty (<= 0).
          bad: ``()`` bool, the state is bad (``IsStateOK`` false).
        """
        reward = clip_penalty + self.speed
        reward = reward + self.overload
        reward = reward + self.posture
        reward = reward + self.face_fall
        for term in self.touch:
            reward = reward + term
        return jnp.where(bad, reward - self.crush, reward)


def soft_step(x: jax.Array) -> jax.Array:
    """``SoftStep01``: 0 below 0, 2x² up to ½, 1 − 2(x − 1)² up to 1, then 1.

    Example:
      >>> [float(soft_step(jnp.float32(x))) for x in (-1.0, 0.25, 0.75, 2.0)]
      [0.0, 0.125, 0.875, 1.0]
    """
    low = x * x * 2
    high = 1.0 - (x - 1) * (x - 1) * 2
    return jnp.where(
        x < 0, 0.0, jnp.where(x < 0.5, low, jnp.where(x < 1.0, high, 1.0))
    ).astype(x.dtype)


def reward_terms(state: WalkerState, params: RewardParams) -> RewardTerms:
    """The terms of the reward for the walker state after a control step.

    Args:
      state: the walker after the step (before the −5 m shift: only heights
        and velocities enter, except the face-fall test's x difference).
      params: the weights.

    Returns:
      :class:`RewardTerms`.
    """
    pos, vel = state.pos, state.vel
    dtype = pos.dtype
    f = lambda x: jnp.asarray(x, dtype)  # noqa: E731
    trunk_w, feet_w = f(params.trunk_weight), f(params.feet_weight)
    speed = 0.5 * (vel[3, 0] + vel[4, 0])

    def paw(trunk_joint, paw_joint):
        lifted = jnp.where(state.is_standing[paw_joint], f(0.0), f(0.5))
        return jnp.maximum(
            jnp.minimum(trunk_w * vel[trunk_joint, 1], feet_w),
            feet_w * soft_step(lifted + pos[paw_joint, 1] * 5),
        )

    back, front = paw(3, 0), paw(4, 9)
    # GetOutsideJointImages reports TauW only where ArcActivity != 0.
    tau = jnp.where(state.arc_activity != 0, state.tau_w, f(0.0))
    overload = f(0.0)
    for i in ACTUATED:
        overload = overload + jnp.minimum(jnp.abs(tau[i]), f(params.max_tau))
    s_speed = soft_step(speed)
    falling = (
        (-vel[6, 1] > 0) & (vel[6, 0] - vel[9, 0] > 0) & (pos[6, 0] > pos[9, 0])
    ).astype(dtype)
    touch = f(params.touch_penalty)
    return RewardTerms(
        speed=speed,
        overload=-(overload * f(params.overload_penalty)),
        posture=(jnp.maximum(back, front) - 1) * (1.0 - s_speed),
        face_fall=f(params.face_fall_penalty)
        * (s_speed - 1)
        * falling
        * (-vel[6, 1] + vel[6, 0] - vel[9, 0]),
        touch=tuple(touch * (soft_step(pos[i, 1] * k) - 1) for i, k in _TOUCH),
        crush=f(params.crush_penalty),
    )
