"""The StabilizedPD control law of dotRL's half-cheetah (HalfCheetah.cs PerformAction).

Every sub-step, each actuated joint p gets ``u = atan(-kp·e - kd·ė)·2/π + a``
(e: its relative arc minus the nominal arc, wrapped; ė: its rate from the
links' nominal lengths) and the torque ``clip(u, ±1)·max_tau``; the action adds
to a stabilising PD term, and clipping ``u`` is penalised in the reward.
"""

from __future__ import annotations

import jax.numpy as jnp

from acerjax.envs.paper_cheetah import geometry, model


def torques(pos, vel, action, params):
    """StabilizedPD torques of one sub-step (HalfCheetah.cs:129-159).

    Returns:
      taus: ``[10]`` joint torques (0 except at p = 1, 2, 3, 6, 7, 8).
      excess: ``[6]`` ``|clip(u) - u|`` per actuated joint.
    """
    dtype = pos.dtype
    r, _ = geometry.links(pos)
    ref = jnp.broadcast_to(jnp.asarray([1.0, 0.0], dtype), r.shape)
    arcs = geometry.angle_to(ref, r)  # GetLinkArcs
    dv = vel[1:] - vel[:-1]
    ll = jnp.asarray(model.LINK_LENGTHS, dtype)
    d_arcs = (-r[:, 1] * dv[:, 0] + r[:, 0] * dv[:, 1]) / ll  # GetLinkArcVelocities
    p = model.ACTUATED
    arc = arcs[p] - arcs[p - 1]
    arc = geometry.standardized_arc(arc - jnp.asarray(model.NOMINAL_ARCS[p - 1], dtype))
    d_arc = d_arcs[p] - d_arcs[p - 1]
    pd = jnp.arctan(-arc * params.kp - d_arc * params.kd) * 2 / model.PI
    u = pd + action
    clipped = jnp.clip(u, -1.0, 1.0)
    taus = jnp.zeros(model.N_JOINTS, dtype).at[p].set(clipped * params.max_taus)
    return taus, jnp.abs(clipped - u)
