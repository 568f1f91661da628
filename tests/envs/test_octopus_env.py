"""OctopusArm: API contract, reset distribution, observation, touch, reward, guards."""

from __future__ import annotations

import doctest
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from acerjax.envs.base import BoxActions, DiscreteActions
from acerjax.envs.octopus import (
    OctopusArm,
    OctopusParams,
    OctopusState,
    constants,
    physics_step,
    tip_distance,
    tip_point,
    touches,
)

ENV = OctopusArm()
PARAMS = ENV.default_params

_reset = jax.jit(ENV.reset)
_step = jax.jit(ENV.step)


def _default_state(goal, params=PARAMS, env=ENV):
    return env.reset_to(params, jnp.asarray(goal, jnp.float32))


# --- contract -----------------------------------------------------------------


def test_spaces_and_modes():
    assert ENV.action_space == DiscreteActions(6)
    assert ENV.observation_size == 12
    assert OctopusArm(actions="continuous").action_space == BoxActions(30, 0.0, 1.0)
    with pytest.raises(ValueError):
        OctopusArm(actions="joint")
    with pytest.raises(ValueError):
        OctopusArm(observation="raw")
    assert isinstance(PARAMS, OctopusParams)
    assert PARAMS.action_table.shape == (6, 30)


def test_action_table_is_p2():
    table = np.asarray(PARAMS.action_table).reshape(6, 10, 3)  # [action, k, muscle]
    d, t, v = 0, 1, 2
    assert (table[0, :, d] == 1).all() and table[0].sum() == 10  # all dorsal
    assert (table[1, :, v] == 1).all() and table[1].sum() == 10  # all ventral
    assert (table[2, :, t] == 1).all() and table[2].sum() == 10  # all transverse
    assert (table[3, :5, d] == 1).all() and (table[3, 5:, v] == 1).all()
    assert (table[4, :5, v] == 1).all() and (table[4, 5:, d] == 1).all()
    assert table[3].sum() == table[4].sum() == 10
    assert table[5].sum() == 0


def test_reset_and_step_shapes_dtypes_and_info():
    obs, state = _reset(jax.random.key(0), PARAMS)
    assert isinstance(state, OctopusState)
    assert obs.shape == (12,) and obs.dtype == jnp.float32
    assert state.positions.shape == (22, 2) and state.velocities.shape == (22, 2)
    assert state.time.dtype == jnp.int32 and int(state.time) == 0
    np.testing.assert_array_equal(obs, state.observation)
    obs2, state2, reward, terminated, truncated, info = _step(
        jax.random.key(1), state, jnp.int32(2), PARAMS
    )
    assert obs2.shape == (12,) and reward.shape == () and reward.dtype == jnp.float32
    assert terminated.dtype == jnp.bool_ and truncated.dtype == jnp.bool_
    assert set(info) == {"success", "distance", "nonfinite"}
    assert info["success"].shape == () and info["success"].dtype == jnp.bool_
    assert int(state2.time) == 1
    # The same tree structure in and out (lax.scan can carry it).
    assert jax.tree.structure(state2) == jax.tree.structure(state)


def test_step_does_not_recompile():
    _, state = _reset(jax.random.key(0), PARAMS)
    _step(jax.random.key(1), state, jnp.int32(0), PARAMS)
    before = _step._cache_size()
    _, state2, *_ = _step(jax.random.key(2), state, jnp.int32(3), PARAMS)
    _step(jax.random.key(3), state2, jnp.int32(1), PARAMS)
    assert _step._cache_size() == before


def test_discrete_step_applies_table_row_and_table_is_replaceable():
    _, state = _reset(jax.random.key(4), PARAMS)
    table = np.zeros((6, 30), np.float32)
    table[3, 1::3] = 0.7  # transverse 0.7 everywhere
    params = PARAMS.replace(action_table=jnp.asarray(table))
    _, new, *_ = _step(jax.random.key(5), state, jnp.int32(3), params)
    pos, vel = physics_step(params, state.positions, state.velocities, table[3])
    np.testing.assert_array_equal(new.positions, pos)
    np.testing.assert_array_equal(new.velocities, vel)


def test_continuous_actions():
    env = OctopusArm(actions="continuous")
    _, state = env.reset(jax.random.key(6), PARAMS)
    act = jnp.linspace(0.0, 1.0, 30)
    _, new, *_ = jax.jit(env.step)(jax.random.key(7), state, act, PARAMS)
    pos, _ = physics_step(PARAMS, state.positions, state.velocities, act)
    np.testing.assert_array_equal(new.positions, pos)


def test_docstring_examples():
    import acerjax.envs.octopus.env as env_module
    import acerjax.envs.octopus.physics as physics_module

    for module in (env_module, physics_module):
        result = doctest.testmod(module, optionflags=doctest.ELLIPSIS)
        assert result.attempted > 0 and result.failed == 0, module.__name__


def test_no_key_reuse():
    with jax.debug_key_reuse(True):
        key = jax.random.key(0)
        key_reset, key_step = jax.random.split(key)
        _, state = ENV.reset(key_reset, PARAMS)
        ENV.step(key_step, state, jnp.int32(0), PARAMS)


# --- reset distribution -------------------------------------------------------

_vmapped_reset = jax.jit(jax.vmap(ENV.reset, in_axes=(0, None)))


@pytest.fixture(scope="module")
def reset_batch():
    keys = jax.random.split(jax.random.key(123), 1000)
    return keys, _vmapped_reset(keys, PARAMS)


def test_goal_distribution(reset_batch):
    _, (_, states) = reset_batch
    goal = np.asarray(states.goal)
    r, phi = np.linalg.norm(goal, axis=1), np.arctan2(goal[:, 1], goal[:, 0])
    assert (r > 7.5 - 1e-5).all() and (r < 9.5 + 1e-5).all()
    assert (phi > -math.pi / 4 - 1e-6).all() and (phi < math.pi / 4 + 1e-6).all()
    # Both ends of the ranges are reached (uniform draws).
    assert r.min() < 7.6 and r.max() > 9.4 and phi.min() < -0.7 and phi.max() > 0.7


def test_start_is_perturbed_by_action_1_or_2(reset_batch):
    keys, (obs, states) = reset_batch
    # Jitted like the reset (an eager op-by-op run rounds differently, and the
    # chaotic dynamics amplify that over 100 steps).
    table = jax.jit(ENV.start_table)(PARAMS)
    assert table.positions.shape == (2, 100, 22, 2)
    flat = np.asarray(table.positions).reshape(200, -1)
    pos = np.asarray(states.positions).reshape(1000, -1)
    # Every start pose is one of the 200 table entries (action a held n steps).
    dist = np.abs(pos[:, None, :] - flat[None]).max(-1)
    index = dist.argmin(1)
    assert (dist.min(1) == 0).all()
    action, steps = index // 100, index % 100 + 1
    assert set(np.unique(action)) == {0, 1}
    assert steps.min() <= 3 and steps.max() >= 98
    # Action 1 (all dorsal) curls up, Action 2 (all ventral) down.
    tips = jax.vmap(tip_point)(states.positions)
    assert (np.asarray(tips)[action == 0, 1] > 0).all()
    assert (np.asarray(tips)[action == 1, 1] < 0).all()
    # d_0 is recomputed after the perturbation.
    np.testing.assert_allclose(
        states.distance,
        jax.vmap(tip_distance)(states.positions, states.goal),
        rtol=1e-6,
    )
    assert (np.asarray(states.time) == 0).all()


def test_reset_equals_reset_from_table():
    key = jax.random.key(9)
    obs_a, state_a = _reset(key, PARAMS)
    table = jax.jit(ENV.start_table)(PARAMS)
    obs_b, state_b = jax.jit(ENV.reset_from_table)(key, PARAMS, table)
    np.testing.assert_array_equal(obs_a, obs_b)
    np.testing.assert_array_equal(state_a.positions, state_b.positions)


def test_auto_reset_uses_the_cached_start_table():
    # The wrapper computes the start table once (at reset) and keeps it in its
    # state: its per-step reset must equal a fresh ``reset`` with the same key.
    from acerjax.envs.wrappers import AutoResetWrapper

    wrapped = AutoResetWrapper(ENV)
    _, state = jax.jit(wrapped.reset)(jax.random.key(3), PARAMS)
    table = jax.jit(ENV.start_table)(PARAMS)
    np.testing.assert_array_equal(state.reset_cache.positions, table.positions)
    key = jax.random.key(4)
    obs_a, state_a = _reset(key, PARAMS)
    obs_b, state_b = jax.jit(ENV.reset_with_cache)(key, PARAMS, state.reset_cache)
    np.testing.assert_array_equal(obs_a, obs_b)
    np.testing.assert_array_equal(state_a.positions, state_b.positions)


def test_no_perturbation_option():
    params = PARAMS.replace(perturb_max_steps=0)
    _, state = ENV.reset(jax.random.key(0), params)
    np.testing.assert_array_equal(state.positions, constants.INITIAL_POSITIONS)


# --- vmap over 1000 goals equals the loop ---------------------------------------


ACTIONS = jnp.array([0, 2, 4])  # Actions 1, 3, 5


def _rollout(key, params):
    """reset, then Actions 1, 3, 5: states ``[4]``, observations and rewards ``[3]``."""
    obs, state = ENV.reset(key, params)

    def env_step(state, action):
        obs, next_state, reward, *_ = ENV.step(key, state, action, params)
        return next_state, (state, obs, reward)

    last, (states, obs, rewards) = jax.lax.scan(env_step, state, ACTIONS)
    states = jax.tree.map(lambda a, b: jnp.concatenate([a, b[None]]), states, last)
    return states, obs, rewards


def test_vmap_over_1000_goals_equals_loop(reset_batch):
    keys, (obs_b, state_b) = reset_batch  # vmap(reset) over 1000 keys, float32
    subsample = range(0, 1000, 50)  # 20 of the 1000
    for i in subsample:
        obs, state = _reset(keys[i], PARAMS)
        np.testing.assert_array_equal(state_b.positions[i], state.positions)
        np.testing.assert_allclose(state_b.goal[i], state.goal, rtol=1e-6)
        np.testing.assert_allclose(obs_b[i], obs, rtol=1e-5, atol=1e-6)
    # Stepping: batched and unbatched code round differently, and the arm's
    # pressure law p ∝ sign(q)·√|q| has an infinite slope where an area is at
    # rest (q = 0, as at reset), so whole trajectories drift apart with the
    # CPU's code generation (float64, key 750: 2e-11 after one step, 1e-7
    # after two, 1e-3 after three on an AVX2 machine). Each step is therefore
    # compared from the same state: the batched trajectory's state t stepped
    # alone must give its state t + 1.
    with jax.enable_x64(True):
        params = OctopusParams()
        states_b, obs_b, rew_b = jax.jit(jax.vmap(_rollout, in_axes=(0, None)))(
            keys, params
        )
        assert obs_b.shape == (1000, 3, 12) and rew_b.shape == (1000, 3)
        assert states_b.positions.dtype == jnp.float64
        step = jax.jit(ENV.step)
        for i in subsample:
            for t in range(3):
                before = jax.tree.map(lambda x, i=i, t=t: x[i, t], states_b)
                after = jax.tree.map(lambda x, i=i, t=t: x[i, t + 1], states_b)
                obs, state, reward, *_ = step(keys[i], before, ACTIONS[t], params)
                np.testing.assert_allclose(state.positions, after.positions, atol=1e-8)
                np.testing.assert_allclose(
                    state.velocities, after.velocities, rtol=1e-6, atol=1e-6
                )
                np.testing.assert_allclose(reward, rew_b[i, t], atol=1e-8)
                np.testing.assert_allclose(obs, obs_b[i, t], rtol=1e-6, atol=1e-6)
                np.testing.assert_array_equal(state.time, after.time)


def test_vmap_over_params():
    # Sweeping goal ranges and a physical constant: params are a vmappable pytree.
    radii = jnp.array([7.6, 8.5, 9.4])
    params = jax.tree.map(
        lambda x: jnp.broadcast_to(jnp.asarray(x), (3,) + jnp.shape(x)), PARAMS
    )
    params = params.replace(
        goal_radius_min=radii,
        goal_radius_max=radii + 1e-3,
        pressure=jnp.array([10.0, 10.0, 12.0]),
    )
    obs, states = jax.jit(jax.vmap(ENV.reset, in_axes=(None, 0)))(
        jax.random.key(1), params
    )
    r = np.linalg.norm(np.asarray(states.goal), axis=1)
    np.testing.assert_allclose(r, radii, atol=2e-3)
    # Different pressure → different start table → different start pose.
    assert not np.allclose(states.positions[1], states.positions[2])


# --- touch test ---------------------------------------------------------------


def test_touch_constructed_goals():
    pos = jnp.asarray(constants.INITIAL_POSITIONS, jnp.float32)
    # Last compartment at rest: x ∈ [9, 10], y ∈ [−0.5, 0.5].
    assert touches(pos, jnp.array([9.5, 0.0]))
    assert touches(pos, jnp.array([9.99, 0.49]))
    assert not touches(pos, jnp.array([9.5, 0.5]))  # on the top edge
    assert not touches(pos, jnp.array([10.0, 0.0]))  # on the distal edge
    assert not touches(pos, jnp.array([9.0, 0.2]))  # on the proximal edge
    assert not touches(pos, jnp.array([10.0, 0.5]))  # a vertex
    assert not touches(pos, jnp.array([10.2, 0.0]))  # outside
    assert not touches(pos, jnp.array([8.5, 0.0]))  # inside compartment 8: no
    assert not touches(pos, jnp.array([0.5, 0.0]))  # inside compartment 0: no


def test_touch_on_deformed_arm():
    _, state = _reset(jax.random.key(3), PARAMS)
    pos = state.positions
    last = np.asarray(pos)[constants.COMPARTMENTS[-1]]
    centre = last.mean(0)
    assert touches(pos, jnp.asarray(centre))
    edge_mid = 0.5 * (last[1] + last[2])  # midpoint of the distal edge
    assert not touches(pos, jnp.asarray(edge_mid + 1e-3 * (edge_mid - centre)))
    assert touches(pos, jnp.asarray(edge_mid - 1e-2 * (edge_mid - centre)))


def test_goal_inside_at_start_is_touched_on_first_step():
    obs, state = _default_state([9.5, 0.0])
    _, new, reward, terminated, truncated, info = _step(
        jax.random.key(0), state, jnp.int32(5), PARAMS
    )
    assert bool(terminated) and bool(info["success"]) and not bool(truncated)
    np.testing.assert_allclose(reward, state.distance, rtol=1e-6)  # r = d_t
    assert float(new.distance) == 0.0


# --- reward -------------------------------------------------------------------


def test_rewards_telescope_on_a_driven_success():
    """Return = d_0 − (T − 1): T steps, the touching one contributes d_{T−1}.

    Goal = the tip point after 8 steps of Action 3 (all transverse, the arm
    elongates), so the episode succeeds within ≤ 8 steps.
    """
    with jax.enable_x64(True):
        params = OctopusParams()
        env = OctopusArm()
        pos = jnp.asarray(constants.INITIAL_POSITIONS)
        vel = jnp.zeros_like(pos)
        for _ in range(8):
            pos, vel = physics_step(params, pos, vel, params.action_table[2])
        goal = tip_point(pos)
        obs, state = env.reset_to(params, goal)
        assert not bool(touches(state.positions, goal))
        d0 = float(state.distance)
        step = jax.jit(env.step)
        rewards, distances = [], [d0]
        for t in range(20):
            obs, state, reward, terminated, truncated, info = step(
                jax.random.key(t), state, jnp.int32(2), params
            )
            rewards.append(float(reward))
            if bool(terminated):
                break
            # r = d_t − d_{t+1} − 1 while not reached.
            np.testing.assert_allclose(
                reward, distances[-1] - info["distance"] - 1, atol=1e-12
            )
            distances.append(float(info["distance"]))
        assert bool(info["success"]) and not bool(truncated)
        steps = len(rewards)
        assert 1 < steps <= 8
        assert rewards[-1] == pytest.approx(distances[-1], abs=1e-12)  # r = d_t
        np.testing.assert_allclose(sum(rewards), d0 - (steps - 1), atol=1e-12)


def test_truncation_at_500_steps():
    _, state = _default_state([0.0, 9.0])
    state = state.replace(time=jnp.int32(498))
    _, state, _, terminated, truncated, _ = _step(jax.random.key(0), state, 5, PARAMS)
    assert not bool(truncated) and not bool(terminated)
    _, state, _, terminated, truncated, _ = _step(jax.random.key(0), state, 5, PARAMS)
    assert bool(truncated) and not bool(terminated) and int(state.time) == 500
    # The limit is a parameter.
    _, state = _default_state([0.0, 9.0])
    _, _, _, _, truncated, _ = _step(
        jax.random.key(0), state, 5, PARAMS.replace(max_steps=1)
    )
    assert bool(truncated)


# --- NaN guard ----------------------------------------------------------------


def test_nan_guard_on_state_forced_to_nan():
    obs0, state = _default_state([9.0, 2.0])
    bad = state.replace(velocities=state.velocities.at[5, 0].set(jnp.nan))
    obs, new, reward, terminated, truncated, info = _step(
        jax.random.key(0), bad, jnp.int32(0), PARAMS
    )
    assert float(reward) == -10.0
    assert bool(terminated) and not bool(truncated)
    assert bool(info["nonfinite"]) and not bool(info["success"])
    np.testing.assert_array_equal(obs, obs0)  # the previous observation
    np.testing.assert_array_equal(new.observation, obs0)
    assert np.isfinite(np.asarray(obs)).all()


def test_nan_guard_on_nan_action():
    env = OctopusArm(actions="continuous")
    obs0, state = env.reset_to(PARAMS, jnp.array([9.0, 2.0]))
    obs, new, reward, terminated, _, info = jax.jit(env.step)(
        jax.random.key(0), state, jnp.full(30, jnp.nan), PARAMS
    )
    assert float(reward) == -10.0 and bool(terminated) and bool(info["nonfinite"])
    np.testing.assert_array_equal(obs, obs0)
    np.testing.assert_array_equal(new.positions, state.positions)


# --- observation against an independent NumPy computation -------------------------


def _np_angle(a, b):
    return math.atan2(a[0] * b[1] - a[1] * b[0], a[0] * b[0] + a[1] * b[1])


def _np_observation(pos, vel, goal, mode):
    """docs/octopus_arm.md §6 / paper Table 1, written from the definitions."""
    pos, vel, goal = (np.asarray(a, np.float64) for a in (pos, vel, goal))
    m = np.concatenate([constants.PAIR_MASSES, constants.PAIR_MASSES])
    pair = np.concatenate([np.arange(11), np.arange(11)])
    first = (1, 5, 9) if mode == "paper" else (1, 4, 9)
    frames = []
    for f in first:
        sel = pair >= f
        frames.append((m[sel, None] * pos[sel]).sum(0) / m[sel].sum())
    r_g, phi_g = np.linalg.norm(goal), math.atan2(goal[1], goal[0])
    sel1 = pair >= 1
    p1 = frames[0]
    if mode == "paper":
        v = (m[sel1, None] * vel[sel1]).sum(0) / m[sel1].sum()
        r_dot = p1 @ v / np.linalg.norm(p1)
        phi_dot = (p1[0] * v[1] - p1[1] * v[0]) / (p1 @ p1)
    else:
        v = vel[sel1].sum(0) / m[sel1].sum()  # the dotRL Σv/Σm
        speed = np.linalg.norm(v)
        ang = _np_angle(p1, v)
        r_dot = speed * math.cos(ang) if speed >= 1e-7 else 0.0
        phi_dot = speed * math.sin(ang) if speed >= 1e-7 else 0.0
    dr = [np.linalg.norm(p) - r_g for p in frames]
    dphi = [_np_angle(goal, p) for p in frames]
    if mode == "paper":
        raw = [(r_g - 10) / 3, phi_g, dr[0] / 3, dphi[0], r_dot / 0.01, phi_dot / 0.01]
    else:
        raw = [(r_g - 10) / 3, phi_g, r_dot / 0.01, phi_dot / 0.01, dr[0] / 3, dphi[0]]
    raw += [dr[1] / 3, dphi[1], dr[2] / 3, dphi[2], np.sign(dr[2]), np.sign(dphi[2])]
    return np.array(raw)


@pytest.mark.parametrize("mode", ["paper", "dotrl"])
def test_observation_matches_numpy(mode):
    env = OctopusArm(observation=mode)
    with jax.enable_x64(True):
        params = OctopusParams()
        obs, state = jax.jit(env.reset)(jax.random.key(11), params)
        for action in (0, 3, 1):
            want = _np_observation(state.positions, state.velocities, state.goal, mode)
            np.testing.assert_allclose(obs, want, rtol=1e-9, atol=1e-12)
            obs, state, *_ = env.step(
                jax.random.key(0), state, jnp.int32(action), params
            )


def test_observation_modes_differ_as_specified():
    _, state = _reset(jax.random.key(2), PARAMS)
    _, state, *_ = _step(jax.random.key(0), state, jnp.int32(0), PARAMS)
    paper = np.asarray(
        ENV.reset_to(PARAMS, state.goal, state.positions, state.velocities)[0]
    )
    dotrl_env = OctopusArm(observation="dotrl")
    dotrl = np.asarray(
        dotrl_env.reset_to(PARAMS, state.goal, state.positions, state.velocities)[0]
    )
    # Same goal, frame 1 and frame 3 entries, reordered (paper s2, s3 = C# 4, 5).
    np.testing.assert_allclose(
        paper[[0, 1, 2, 3, 8, 9, 10, 11]], dotrl[[0, 1, 4, 5, 8, 9, 10, 11]], rtol=1e-6
    )
    # Frame 2 differs (last 5 vs last 6 compartments).
    assert not np.allclose(paper[6], dotrl[6])


@pytest.mark.parametrize(
    "change, field",
    [
        ({"n_substeps": 0}, "n_substeps"),
        ({"substep_unroll": 0}, "substep_unroll"),
        ({"perturb_min_steps": 0}, "perturb_min_steps"),
        ({"perturb_min_steps": 101}, "perturb_min_steps"),
        ({"start_actions": (0, 6)}, "start_actions"),
        ({"action_table": jnp.zeros((6, 29))}, "action_table"),
    ],
)
def test_bad_params_raise_naming_the_field(change, field):
    params = PARAMS.replace(**change)
    with pytest.raises(ValueError, match=field):
        ENV.reset(jax.random.key(0), params)


def test_discrete_table_must_have_six_rows():
    params = PARAMS.replace(action_table=jnp.zeros((8, 30)))
    _, state = ENV.reset_to(PARAMS, jnp.array([9.0, 0.0]))
    with pytest.raises(ValueError, match="action_table"):
        ENV.step(jax.random.key(0), state, jnp.int32(0), params)
