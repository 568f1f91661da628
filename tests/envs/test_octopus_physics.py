"""Octopus-arm physics against the ICML'06 golden trajectories and a NumPy reference.

Golden data: ``tests/data/octopus`` (recorded from the original 2006 jar,
which clamps all activations to [0, 1]). The dynamics amplify rounding (the
square-root pressure law has an infinite slope at the rest area), so the main
check is teacher-forced: every recorded state is stepped once with its action and
compared with the next recorded state.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from acerjax.envs.octopus import (
    OctopusArm,
    compartment_areas,
    constants,
    physics_step,
    tip_point,
)
from acerjax.envs.octopus.physics import (
    _accelerations,
    _coefficients,
    _physical,
    _split,
)

# Measured here (jax 0.10.2, CPU): float64 max position error 2.3e-7 (seq06 step
# 27, a step whose own sensitivity to 1e-16 input noise is 1.3e-6), median 4e-15;
# float32 max 8.2e-3 (median 2e-6): rounding of the compartment areas in float32
# is amplified by the square-root pressure law.
F64_POS_TOL, F64_VEL_TOL = 1e-6, 1e-5
F32_POS_TOL, F32_VEL_TOL = 2e-2, 0.15
F32_POS_MEDIAN_TOL = 1e-4

_batched_step = jax.jit(jax.vmap(physics_step, in_axes=(None, 0, 0, 0)))


def _teacher_forced(golden, dtype):
    """Max |error| of one-step predictions over all sequences (pos, vel, median)."""
    params = OctopusArm().default_params
    pos = np.concatenate([g["positions"][:-1] for g in golden.values()])
    vel = np.concatenate([g["velocities"][:-1] for g in golden.values()])
    act = np.concatenate([g["actions"] for g in golden.values()])
    want_pos = np.concatenate([g["positions"][1:] for g in golden.values()])
    want_vel = np.concatenate([g["velocities"][1:] for g in golden.values()])
    got_pos, got_vel = _batched_step(
        params, pos.astype(dtype), vel.astype(dtype), act.astype(dtype)
    )
    assert got_pos.dtype == dtype and got_vel.dtype == dtype
    pos_err = np.abs(np.asarray(got_pos, np.float64) - want_pos)
    vel_err = np.abs(np.asarray(got_vel, np.float64) - want_vel)
    return pos_err.max(), vel_err.max(), np.median(pos_err)


def test_golden_has_all_sequences(octopus_golden):
    assert len(octopus_golden) == 7
    for g in octopus_golden.values():
        assert g["positions"].shape == (201, 22, 2) and g["actions"].shape == (200, 30)


def test_teacher_forced_one_step_float64(octopus_golden):
    with jax.enable_x64(True):
        pos_err, vel_err, _ = _teacher_forced(octopus_golden, np.float64)
    assert pos_err < F64_POS_TOL, pos_err
    assert vel_err < F64_VEL_TOL, vel_err


def test_teacher_forced_one_step_float32(octopus_golden):
    pos_err, vel_err, median = _teacher_forced(octopus_golden, np.float32)
    assert pos_err < F32_POS_TOL, pos_err
    assert vel_err < F32_VEL_TOL, vel_err
    assert median < F32_POS_MEDIAN_TOL, median


def _free_run(params, pos0, vel0, actions):
    def body(carry, act):
        pos, vel = _batched_step(params, *carry, act)
        return (pos, vel), pos

    _, traj = jax.lax.scan(body, (pos0, vel0), jnp.swapaxes(actions, 0, 1))
    return jnp.swapaxes(traj, 0, 1)


_free_run_jit = jax.jit(_free_run)


@pytest.fixture(scope="module")
def free_run_f64(octopus_golden):
    """Free-running float64 trajectories [7, 200, 22, 2] from the recorded start."""
    with jax.enable_x64(True):
        params = OctopusArm().default_params
        pos0 = np.stack([g["positions"][0] for g in octopus_golden.values()])
        vel0 = np.stack([g["velocities"][0] for g in octopus_golden.values()])
        actions = np.stack([g["actions"] for g in octopus_golden.values()])
        traj = np.asarray(_free_run_jit(params, pos0, vel0, actions))
    assert traj.dtype == np.float64
    want = np.stack([g["positions"][1:] for g in octopus_golden.values()])
    return traj, want


def test_free_run_first_steps_float64(free_run_f64):
    # Measured: ≤ 2e-8 over the first 5 steps (errors then grow to ~1e-2, see
    # tests/data/octopus/README.md).
    traj, want = free_run_f64
    err = np.abs(traj[:, :5] - want[:, :5]).max()
    assert err < 1e-6, err


def test_free_run_long_horizon_coarse(free_run_f64):
    # Long horizons only on coarse quantities: last-compartment centre within
    # 0.2 over all 200 steps (measured ≤ 0.06), areas near 1.
    traj, want = free_run_f64
    tips = jax.vmap(jax.vmap(tip_point))(traj)
    want_tips = jax.vmap(jax.vmap(tip_point))(want)
    assert np.linalg.norm(tips - want_tips, axis=-1).max() < 0.2
    areas = jax.vmap(jax.vmap(compartment_areas))(traj)
    assert np.all(np.abs(areas - 1.0) < 0.05)


# --- independent NumPy reference of the force laws (docs/octopus_arm.md §3) ---


def _unit(v):
    n = np.linalg.norm(v)
    return v / n if n > 0 else np.zeros(2)


def _reference_accelerations(params, pos, vel, act):
    """Loop-over-elements NumPy version of docs/octopus_arm.md §2.4/§3 (float64)."""
    force = np.zeros((22, 2))
    act = np.clip(act, 0.0, 1.0)
    r90 = lambda v: np.array([-v[1], v[0]])  # noqa: E731
    for k, (d, dt, tv, v) in enumerate(constants.COMPARTMENTS):
        # Muscles [dorsal, transverse, ventral]; rest length and width 1.
        for j, (a, b) in enumerate(constants.MUSCLES[3 * k : 3 * k + 3]):
            scale = 1.0 if j == 1 else 0.5  # transverse μ L0, longitudinal ½ μ w²/L0
            e = pos[b] - pos[a]
            u = _unit(e)
            lam = np.linalg.norm(e) / 1.0
            tension = 0.0
            if lam > params.muscle_min_length:
                tension = (
                    scale * params.muscle_active * act[3 * k + j]
                    + scale * params.muscle_passive
                ) * (lam - params.muscle_min_length)
            tension += scale * params.muscle_damping * np.dot(vel[a] - vel[b], u)
            force[a] += tension * u
            force[b] -= tension * u
        # Pressure.
        verts = [d, dt, tv, v]
        area = 0.5 * np.dot(r90(pos[tv] - pos[d]), pos[dt] - pos[v])
        q = params.pressure * (abs(area) - 1.0)
        p = np.sign(area) * np.sign(q) * np.sqrt(abs(q))
        for i in range(4):
            prev, cur, nxt = verts[i - 1], verts[i], verts[(i + 1) % 4]
            e = pos[nxt] - pos[prev]
            force[cur] += p * np.array([e[1], -e[0]])
        # Axial drag on dt (axis from d) and tv (axis from v).
        for node, axial in ((dt, d), (tv, v)):
            axis = _unit(pos[node] - pos[axial])
            vt = np.dot(vel[node], axis)
            vp = vel[node] - vt * axis
            force[node] += -params.friction_tangential * abs(vt) * vt * axis
            force[node] += -params.friction_perpendicular * np.linalg.norm(vp) * vp
    masses = np.concatenate([constants.PAIR_MASSES, constants.PAIR_MASSES])
    for i in range(22):
        # Gravity and buoyancy.
        force[i, 1] -= params.gravity * masses[i]
        if params.surface_level - pos[i, 1] > 0:
            force[i, 1] += params.gravity * masses[i]
        # Repulsion from all other nodes.
        for j in range(22):
            r = pos[i] - pos[j]
            dist = np.linalg.norm(r)
            if i != j and 0 < dist < params.repulsion_threshold:
                force[i] += (
                    params.repulsion_constant / dist**params.repulsion_power * r / dist
                )
    acc = force / masses[:, None]
    acc[[0, 11]] = 0.0  # fixed base
    return acc


def _jax_accelerations(params, pos, vel, act):
    coef = _coefficients(_physical(params, jnp.float64))
    x, y = _split(jnp.asarray(pos))
    vx, vy = _split(jnp.asarray(vel))
    act = jnp.clip(jnp.asarray(act), 0.0, 1.0).reshape(10, 3)
    ax, ay = _accelerations(
        coef, x, y, vx, vy, jnp.stack([act[:, 0], act[:, 2]]), act[:, 1]
    )
    return np.stack([np.asarray(ax).reshape(-1), np.asarray(ay).reshape(-1)], -1)


def _random_configurations(rng, n):
    """Perturbed poses with close nodes, an inverted compartment, a node above
    the surface, a zero-length muscle and out-of-range activations."""
    out = []
    for i in range(n):
        pos = constants.INITIAL_POSITIONS + rng.normal(0, 0.15, (22, 2))
        pos[[0, 11]] = constants.INITIAL_POSITIONS[[0, 11]]
        vel = rng.normal(0, 0.2, (22, 2))
        vel[[0, 11]] = 0.0
        if i % 4 == 1:  # squash a pair and a diagonal: repulsion active
            pos[constants.lower(5)] = pos[constants.upper(5)] + [0.05, -0.3]
            pos[constants.upper(7)] = pos[constants.lower(8)] + [0.2, 0.1]
        if i % 4 == 2:  # inverted compartment, node above the surface
            pos[[constants.upper(4), constants.lower(4)]] = pos[
                [constants.lower(4), constants.upper(4)]
            ]
            pos[constants.upper(10)] = [5.0, 12.5]
        if i % 4 == 3:  # zero-length dorsal muscle (coincident nodes)
            pos[constants.upper(3)] = pos[constants.upper(2)]
        act = rng.uniform(-0.5, 1.5, 30)
        out.append((pos, vel, act))
    return out


def test_forces_match_numpy_reference():
    rng = np.random.default_rng(0)
    with jax.enable_x64(True):
        params = OctopusArm().default_params
        for pos, vel, act in _random_configurations(rng, 12):
            want = _reference_accelerations(params, pos, vel, act)
            got = _jax_accelerations(params, pos, vel, act)
            np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-12)


def test_repulsion_is_exercised_by_reference_check():
    # Guard for the test above: its squashed poses must switch repulsion on,
    # since the golden data barely do (closest recorded pair 0.6996).
    rng = np.random.default_rng(0)
    pos, vel, act = _random_configurations(rng, 2)[1]
    with jax.enable_x64(True):
        params = OctopusArm().default_params
        off = params.replace(repulsion_constant=0.0)
        diff = _jax_accelerations(params, pos, vel, act) - _jax_accelerations(
            off, pos, vel, act
        )
    assert np.abs(diff).max() > 0.1


# --- properties ---------------------------------------------------------------


def test_activations_are_clamped():
    params = OctopusArm().default_params
    pos = jnp.asarray(constants.INITIAL_POSITIONS, jnp.float32)
    vel = jnp.zeros_like(pos)
    raw = jnp.linspace(-2.0, 3.0, 30)
    a = physics_step(params, pos, vel, raw)
    b = physics_step(params, pos, vel, jnp.clip(raw, 0.0, 1.0))
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])


def test_dtype_follows_inputs():
    params = OctopusArm().default_params
    pos = np.asarray(constants.INITIAL_POSITIONS)
    act = np.full(30, 0.5)
    out = physics_step(params, pos.astype(np.float32), 0 * pos.astype(np.float32), act)
    assert out[0].dtype == jnp.float32 and out[1].dtype == jnp.float32
    with jax.enable_x64(True):
        params64 = OctopusArm().default_params
        out64 = physics_step(params64, pos, 0 * pos, act)
        assert out64[0].dtype == jnp.float64
        # float32 inputs stay float32 even with x64 on (constants don't promote).
        out32 = physics_step(
            params64, pos.astype(np.float32), 0 * pos.astype(np.float32), act
        )
        assert out32[0].dtype == jnp.float32
        np.testing.assert_allclose(out32[0], out[0], atol=1e-6)


def test_base_stays_fixed():
    params = OctopusArm().default_params
    pos = jnp.asarray(constants.INITIAL_POSITIONS, jnp.float32)
    new_pos, new_vel = physics_step(params, pos, jnp.ones_like(pos), jnp.ones(30))
    base = np.array([constants.upper(0), constants.lower(0)])
    np.testing.assert_array_equal(np.asarray(new_pos)[base], np.asarray(pos)[base])
    np.testing.assert_array_equal(np.asarray(new_vel)[base], 0.0)
    assert np.abs(np.asarray(new_pos) - np.asarray(pos)).max() > 1e-3


@jax.jit
def _random_rollout(key, params):
    """[B=50] arms × 200 control steps of i.i.d. U(0, 1) activations (10⁴ steps)."""
    batch, steps = 50, 200
    pos0 = jnp.broadcast_to(
        jnp.asarray(constants.INITIAL_POSITIONS, jnp.float32), (batch, 22, 2)
    )

    def control_step(carry, key_t):
        pos, vel, lo, hi, finite = carry
        act = jax.random.uniform(key_t, (batch, 30))
        pos, vel = jax.vmap(physics_step, in_axes=(None, 0, 0, 0))(
            params, pos, vel, act
        )
        areas = jax.vmap(compartment_areas)(pos)
        finite &= jnp.all(jnp.isfinite(pos)) & jnp.all(jnp.isfinite(vel))
        return (
            pos,
            vel,
            jnp.minimum(lo, areas.min()),
            jnp.maximum(hi, areas.max()),
            finite,
        ), None

    init = (pos0, jnp.zeros_like(pos0), jnp.inf, -jnp.inf, jnp.array(True))
    (pos, _, lo, hi, finite), _ = jax.lax.scan(
        control_step, init, jax.random.split(key, steps)
    )
    return pos, lo, hi, finite


@pytest.mark.slow
def test_long_random_rollout_finite_and_area_preserving():
    pos, lo, hi, finite = _random_rollout(
        jax.random.key(0), OctopusArm().default_params
    )
    assert bool(finite)
    # Areas stay near A0 = 1 (pressure law); measured about 0.98–1.01.
    assert 0.95 < float(lo) <= float(hi) < 1.05, (float(lo), float(hi))
    assert np.isfinite(np.asarray(pos)).all()


def test_batching_rule_matches_single_calls():
    """The batch-last vmap rule (any mix of batched inputs, nested vmap, batched
    params) computes what the unbatched step computes (float64, a smooth state)."""
    rng = np.random.default_rng(1)
    with jax.enable_x64(True):
        params = OctopusArm().default_params
        pos = np.broadcast_to(constants.INITIAL_POSITIONS, (2, 3, 22, 2)).copy()
        pos[..., 1:11, :] += rng.normal(0, 0.02, (2, 3, 10, 2))
        vel = rng.normal(0, 0.01, (2, 3, 22, 2))
        act = rng.uniform(0, 1, (2, 3, 30))
        single = jax.jit(physics_step)
        want = np.stack(
            [
                np.stack(
                    [
                        single(params, pos[i, j], vel[i, j], act[i, j])[0]
                        for j in range(3)
                    ]
                )
                for i in range(2)
            ]
        )
        nested = jax.jit(
            jax.vmap(
                jax.vmap(physics_step, in_axes=(None, 0, 0, 0)), in_axes=(None, 0, 0, 0)
            )
        )
        np.testing.assert_allclose(nested(params, pos, vel, act)[0], want, atol=1e-10)
        # Only the activations batched.
        one_state = jax.jit(jax.vmap(physics_step, in_axes=(None, None, None, 0)))
        got = one_state(params, pos[0, 0], vel[0, 0], act[:, 0])[0]
        want0 = np.stack(
            [single(params, pos[0, 0], vel[0, 0], act[i, 0])[0] for i in range(2)]
        )
        np.testing.assert_allclose(got, want0, atol=1e-10)
        # Batched physical parameters.
        batched = params.replace(pressure=jnp.array([10.0, 12.0]))
        axes = jax.tree.map(lambda _: None, params).replace(pressure=0)
        got = jax.jit(jax.vmap(physics_step, in_axes=(axes, None, None, None)))(
            batched, pos[0, 0], vel[0, 0], act[0, 0]
        )[0]
        want1 = single(params.replace(pressure=12.0), pos[0, 0], vel[0, 0], act[0, 0])[
            0
        ]
        np.testing.assert_allclose(got[1], want1, atol=1e-10)
        np.testing.assert_allclose(got[0], want[0, 0], atol=1e-10)


def test_gradients_flow_through_the_step():
    # Reverse mode works (the batching rule is bypassed for derivatives); checked
    # against central differences on a short integration.
    with jax.enable_x64(True):
        params = OctopusArm().default_params.replace(n_substeps=2, substep_unroll=1)
        pos = jnp.asarray(constants.INITIAL_POSITIONS)

        def tip_velocity(act):
            return physics_step(params, pos, jnp.zeros_like(pos), act)[1][9, 1]

        a0 = jnp.full(30, 0.5)
        grad = jax.jit(jax.grad(tip_velocity))(a0)
        eps = 1e-6
        for i in (25, 28, 29):
            fd = (
                tip_velocity(a0.at[i].add(eps)) - tip_velocity(a0.at[i].add(-eps))
            ) / (2 * eps)
            np.testing.assert_allclose(grad[i], fd, rtol=1e-5)
