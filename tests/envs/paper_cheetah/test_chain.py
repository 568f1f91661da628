"""The chain solve (AJoints.cs) on cases with a hand-derived answer.

The recorded dotRL runs test the solve inside whole control steps
(test_walker.py); here single solves are checked against physics: a free
chain at rest falls with g, a pinned joint does not move, an impact leaves the
pinned joint at rest and every link rigid, a stiff joint keeps its arc.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from acerjax.envs.paper_cheetah import chain, geometry, model, walker

N = model.N_JOINTS


@pytest.fixture(scope="module")
def solve():
    return jax.jit(chain.solve)


def _constraints(led=(), lead_acc=None, stiff_limits=()):
    """Always-stiff joints 4, 5 at their start arcs, plus the given ones."""
    led_mask = np.zeros(N, bool)
    led_mask[list(led)] = True
    stiff = np.asarray(model.ALWAYS_STIFF).copy()
    arc_w = np.nan_to_num(model.ALWAYS_STIFF_ARC_W).copy()
    for j, arc in stiff_limits:
        stiff[j] = True
        arc_w[j] = arc
    return chain.Constraints(
        led=jnp.asarray(led_mask),
        lead_acc=jnp.zeros((N, 2)) if lead_acc is None else jnp.asarray(lead_acc),
        stiff=jnp.asarray(stiff),
        arc_w=jnp.asarray(arc_w),
        const_acc=jnp.zeros(N, bool),
        alpha_w=jnp.zeros(N),
    )


def _rigid_rates(pos, vel):
    # d/dt |x_{k+1} - x_k| / |.|: (v_{k+1} - v_k)·r_k, zero for rigid links.
    r, _ = geometry.links(pos)
    return np.einsum("kd,kd->k", np.asarray(vel[1:] - vel[:-1]), np.asarray(r))


def test_free_chain_at_rest_falls_with_gravity(solve):
    # Start pose: exact link lengths (up to rounding), no velocity, no torque:
    # every point accelerates with (0, -g) and no constraint torque acts.
    pos = walker.start_state().pos
    sol = solve(
        pos, jnp.zeros((N, 2)), _constraints(), jnp.zeros(N), jnp.asarray(False)
    )
    want = np.tile([0.0, -model.GRAVITY], (N, 1))
    np.testing.assert_allclose(sol.acc, want, rtol=0, atol=1e-9)
    np.testing.assert_allclose(sol.tau_w, 0.0, atol=1e-9)


def test_pinned_paw_stays_and_torques_balance(solve):
    # Paw 0 on the ground (led, a = 0), a torque at joint 2: the paw does not
    # accelerate; links keep their lengths to first order (zero rates stay zero
    # only if (a_{k+1} - a_k)·r_k equals the centripetal term, 0 at rest).
    pos = walker.start_state().pos
    taus = jnp.zeros(N).at[2].set(30.0)
    sol = solve(pos, jnp.zeros((N, 2)), _constraints(led=[0]), taus, jnp.asarray(False))
    np.testing.assert_array_equal(sol.acc[0], [0.0, 0.0])
    np.testing.assert_allclose(_rigid_rates(pos, sol.acc), 0.0, atol=1e-6)
    # The torque makes the chain deviate from free fall.
    assert np.abs(np.asarray(sol.acc[3]) - [0.0, -model.GRAVITY]).max() > 1.0


def test_impact_stops_the_plunging_joint_and_keeps_links_rigid(solve):
    # Everything falls at 1 m/s and spins a little; the paw hits the ground:
    # led with aW = -v, under `impact` the solve returns velocity jumps.
    pos = walker.start_state().pos
    rng = np.random.default_rng(0)
    # A rigid motion: common (0.3, -1) plus a rotation about joint 0.
    omega = 0.7
    rel = np.asarray(pos - pos[0])
    vel = jnp.asarray(
        np.array([0.3, -1.0]) + omega * np.stack([-rel[:, 1], rel[:, 0]], 1)
    )
    assert np.abs(_rigid_rates(pos, vel)).max() < 1e-12
    lead = np.zeros((N, 2))
    lead[0] = -np.asarray(vel[0])
    cons = _constraints(led=[0], lead_acc=lead)
    sol = solve(pos, vel, cons, jnp.asarray(rng.normal(size=N)), jnp.asarray(True))
    after = vel + sol.acc
    np.testing.assert_allclose(after[0], 0.0, atol=1e-12)
    np.testing.assert_allclose(_rigid_rates(pos, after), 0.0, atol=1e-9)
    # Stiff joints 4 and 5 keep their arc rate (0 before, 0 after).
    arc_rates = np.asarray(geometry.joint_arc_velocities(pos, after))
    np.testing.assert_allclose(arc_rates[4:6], 0.0, atol=1e-9)
    # Torques are ignored under impact: the same jumps without them.
    sol0 = solve(pos, vel, cons, jnp.zeros(N), jnp.asarray(True))
    np.testing.assert_array_equal(sol.acc, sol0.acc)


def test_stiff_joint_keeps_its_arc_acceleration_zero_at_rest(solve):
    # Joint 2 held stiff at its current arc, a torque on it: its relative arc
    # acceleration is zero (the Baumgarte terms vanish at rest on target), and
    # the constraint torque TauW cancels the applied one.
    pos = walker.start_state().pos
    arc2 = float(geometry.joint_arcs(pos)[2])
    taus = jnp.zeros(N).at[2].set(40.0)
    cons = _constraints(stiff_limits=[(2, arc2)])
    sol = solve(pos, jnp.zeros((N, 2)), cons, taus, jnp.asarray(False))
    arc_acc = np.asarray(geometry.joint_arc_accelerations(pos, sol.acc))
    assert abs(arc_acc[2]) < 1e-8
    np.testing.assert_allclose(float(sol.tau_w[2]), -40.0, rtol=1e-9)
    # Free, the same torque bends joint 2.
    free = solve(pos, jnp.zeros((N, 2)), _constraints(), taus, jnp.asarray(False))
    assert abs(float(geometry.joint_arc_accelerations(pos, free.acc)[2])) > 1.0


def test_angle_to_matches_arctan2_in_every_quadrant():
    angles = np.linspace(-np.pi + 1e-6, np.pi - 1e-6, 721)
    a = np.stack(
        [np.cos(0.3) * np.ones_like(angles), np.sin(0.3) * np.ones_like(angles)], 1
    )
    b = np.stack([np.cos(0.3 + angles), np.sin(0.3 + angles)], 1)
    got = np.asarray(geometry.angle_to(jnp.asarray(a), jnp.asarray(b)))
    np.testing.assert_allclose(got, angles, rtol=0, atol=1e-12)
    wrapped = np.asarray(geometry.standardized_arc(jnp.asarray(angles + 2 * np.pi)))
    np.testing.assert_allclose(wrapped, angles, atol=1e-12)
