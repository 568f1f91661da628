"""Tests of the MJX half-cheetah adapter against brax itself.

The independent reference is brax's own ``halfcheetah`` env (``reset``/``step``
called directly, with the action clipped by hand): the adapter must add the
time limit, clipping and ``info`` without changing brax's physics or reward.
MJX compiles slowly on CPU, so every jitted function is built once per module.
"""

import doctest

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import acerjax.envs.cheetah as cheetah_module
from acerjax.envs.base import BoxActions, Environment
from acerjax.envs.cheetah import (
    DIVERGED_OBS,
    HalfCheetah,
    HalfCheetahParams,
    HalfCheetahState,
)

N_STEPS = 4  # short rollouts: each CPU step is cheap once compiled
N_ENVS = 3


@pytest.fixture(scope="module")
def env():
    return HalfCheetah()


@pytest.fixture(scope="module")
def fns(env):
    """Jitted adapter and brax functions, compiled once for the module."""
    brax_env = env.brax_env
    return {
        "reset": jax.jit(env.reset),
        "step": jax.jit(env.step),
        "brax_reset": jax.jit(brax_env.reset),
        "brax_step": jax.jit(brax_env.step),
    }


@pytest.fixture(scope="module")
def actions():
    """``[N_STEPS, 6]`` actions, partly outside [-1, 1] to exercise clipping."""
    return 2.0 * jax.random.uniform(
        jax.random.key(7), (N_STEPS, 6), minval=-1.0, maxval=1.0
    )


def _leaves_equal(a, b):
    la, lb = jax.tree.leaves(a), jax.tree.leaves(b)
    assert len(la) == len(lb)
    for x, y in zip(la, lb, strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_interface(env):
    assert isinstance(env, Environment)
    assert env.observation_size == 17
    assert env.action_space == BoxActions(6, -1.0, 1.0)
    assert env.default_params.max_steps == 1000
    # brax's halfcheetah: 5 MuJoCo steps of 0.01 s per control step.
    assert env.dt == pytest.approx(0.05)


def test_reset_and_step_shapes_dtypes(env, fns):
    params = env.default_params
    obs, state = fns["reset"](jax.random.key(0), params)
    assert isinstance(state, HalfCheetahState)
    assert obs.shape == (17,) and obs.dtype == jnp.float32
    assert state.time.shape == () and state.time.dtype == jnp.int32
    out = fns["step"](jax.random.key(1), state, jnp.zeros(6), params)
    obs, state, reward, terminated, truncated, info = out
    assert obs.shape == (17,) and obs.dtype == jnp.float32
    assert reward.shape == () and reward.dtype == jnp.float32
    assert terminated.shape == () and terminated.dtype == jnp.bool_
    assert truncated.shape == () and truncated.dtype == jnp.bool_
    assert set(info) == {
        "success",
        "forward_reward",
        "ctrl_cost",
        "x_position",
        "diverged",
    }
    for k in ("success", "diverged"):
        assert info[k].shape == () and info[k].dtype == jnp.bool_ and not info[k], k
    for k in ("forward_reward", "ctrl_cost", "x_position"):
        assert info[k].shape == () and info[k].dtype == jnp.float32, k
    assert int(state.time) == 1
    assert np.all(np.isfinite(np.asarray(obs)))


def test_reset_matches_brax(env, fns):
    key = jax.random.key(3)
    obs, state = fns["reset"](key, env.default_params)
    ref = fns["brax_reset"](key)
    np.testing.assert_array_equal(obs, ref.obs)
    _leaves_equal(state.brax_state.pipeline_state, ref.pipeline_state)
    # Different keys give different initial poses (brax's reset noise).
    obs2, _ = fns["reset"](jax.random.key(4), env.default_params)
    assert not np.allclose(obs, obs2)


def test_rewards_and_obs_match_brax(env, fns, actions):
    """Adapter rollout == brax rollout fed the hand-clipped actions."""
    params = env.default_params
    key = jax.random.key(5)
    _, state = fns["reset"](key, params)
    ref = fns["brax_reset"](key)
    for t in range(N_STEPS):
        obs, state, reward, terminated, truncated, info = fns["step"](
            jax.random.key(100 + t), state, actions[t], params
        )
        ref = fns["brax_step"](ref, jnp.clip(actions[t], -1.0, 1.0))
        np.testing.assert_array_equal(obs, ref.obs)
        np.testing.assert_array_equal(reward, ref.reward)
        np.testing.assert_array_equal(info["forward_reward"], ref.metrics["reward_run"])
        np.testing.assert_array_equal(info["ctrl_cost"], -ref.metrics["reward_ctrl"])
        assert not terminated and not truncated
    # The cheetah actually moved (a frozen sim would match trivially).
    assert not np.allclose(obs, fns["brax_reset"](key).obs, atol=1e-3)


def test_actions_are_clipped(env, fns):
    """An action outside [-1, 1] acts and costs like its clipped version."""
    params = env.default_params
    key = jax.random.key(6)
    _, state = fns["reset"](key, params)
    big = jnp.array([3.0, -2.5, 0.5, 1.5, -0.2, -4.0])
    clipped = jnp.clip(big, -1.0, 1.0)
    out_big = fns["step"](jax.random.key(0), state, big, params)
    out_clipped = fns["step"](jax.random.key(0), state, clipped, params)
    _leaves_equal(out_big, out_clipped)
    # Reference: brax's control cost on the clipped action, 0.1 * |a|^2.
    expected_cost = 0.1 * float(np.sum(np.square(np.clip(np.asarray(big), -1, 1))))
    np.testing.assert_allclose(out_big[5]["ctrl_cost"], expected_cost, rtol=1e-6)
    # Unclipped, brax applies the same torque (MuJoCo clamps ctrl to the
    # actuators' ctrlrange) but charges for the excess: the clip matters.
    brax_start = fns["brax_reset"](key)
    raw = fns["brax_step"](brax_start, big)
    np.testing.assert_array_equal(raw.obs, out_big[0])
    assert float(raw.reward) < float(out_big[2]) - 1.0


def test_truncation_exactly_at_max_steps(env, fns):
    max_steps = 3
    params = HalfCheetahParams(max_steps=max_steps)
    _, state = fns["reset"](jax.random.key(8), params)
    flags = []
    for t in range(max_steps + 1):
        _, state, _, terminated, truncated, info = fns["step"](
            jax.random.key(t), state, jnp.zeros(6), params
        )
        flags.append((bool(terminated), bool(truncated), bool(info["success"])))
    # Steps 1, 2: running; step 3 == max_steps: truncated; never terminal.
    assert flags[:max_steps] == [(False, False, False)] * 2 + [(False, True, False)]
    assert not flags[max_steps][0]


def test_diverged_flag(env, fns):
    """A blown-up state (absurd joint velocity) is flagged, a normal one not."""
    params = env.default_params
    _, state = fns["reset"](jax.random.key(12), params)
    ok = fns["step"](jax.random.key(0), state, jnp.zeros(6), params)
    assert not ok[5]["diverged"]
    physics = state.brax_state.pipeline_state
    # 1e6 rad/s on the back thigh: the next obs is far above DIVERGED_OBS (or
    # not finite), as after the 1-iteration solver's blow-ups.
    qvel = physics.qvel.at[3].set(1e6)
    blown = state.replace(
        brax_state=state.brax_state.replace(pipeline_state=physics.replace(qvel=qvel))
    )
    out = fns["step"](jax.random.key(0), blown, jnp.zeros(6), params)
    assert np.abs(np.nan_to_num(out[0], nan=np.inf)).max() > DIVERGED_OBS
    assert out[5]["diverged"]


def test_vmap_matches_loop(env, fns, actions):
    """A batch of 3 learners stepped under vmap == each stepped alone."""
    params = jax.tree.map(lambda x: jnp.full((N_ENVS,), x), env.default_params)
    keys = jax.random.split(jax.random.key(9), N_ENVS)
    batch_actions = jnp.stack([actions[0], -actions[1], 0.5 * actions[2]])
    v_reset = jax.jit(jax.vmap(env.reset))
    v_step = jax.jit(jax.vmap(env.step))
    obs_b, state_b = v_reset(keys, params)
    step_keys = jax.random.split(jax.random.key(10), N_ENVS)
    out_b = v_step(step_keys, state_b, batch_actions, params)
    assert out_b[0].shape == (N_ENVS, 17) and out_b[2].shape == (N_ENVS,)
    single = env.default_params
    for i in range(N_ENVS):
        obs_i, state_i = fns["reset"](keys[i], single)
        np.testing.assert_allclose(obs_b[i], obs_i, rtol=1e-6, atol=1e-6)
        out_i = fns["step"](step_keys[i], state_i, batch_actions[i], single)
        for got, want in zip(
            jax.tree.leaves(jax.tree.map(lambda x, i=i: x[i], out_b)),
            jax.tree.leaves(out_i),
            strict=True,
        ):
            # vmap may reorder float reductions: equal up to float32 rounding.
            np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)
    assert not np.allclose(out_b[0][0], out_b[0][1])


def test_solver_settings(env, fns):
    assert (env.solver_iterations, env.ls_iterations) == (4, 50)  # from the XML
    fast = HalfCheetah(solver_iterations=1, ls_iterations=4)
    assert (fast.solver_iterations, fast.ls_iterations) == (1, 4)
    assert fast.brax_env.sys.opt.iterations == 1
    assert fast.brax_env.sys.opt.ls_iterations == 4
    assert HalfCheetah(ls_iterations=6).solver_iterations == 4  # one at a time
    # The compiled step really uses the model: once the feet touch the ground
    # (after a few steps of falling), one solver iteration gives other physics.
    params = env.default_params
    _, state = fns["reset"](jax.random.key(11), params)
    for t in range(10):
        _, state, *_ = fns["step"](jax.random.key(t), state, jnp.zeros(6), params)
    a = jnp.full((6,), 0.5)
    obs_default = fns["step"](jax.random.key(0), state, a, params)[0]
    obs_fast = jax.jit(fast.step)(jax.random.key(0), state, a, params)[0]
    assert not np.allclose(obs_default, obs_fast, rtol=0, atol=1e-6)


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"solver_iterations": 0}, "solver_iterations"),
        ({"ls_iterations": -1}, "ls_iterations"),
        ({"solver_iterations": 2.0}, "solver_iterations"),
    ],
)
def test_invalid_solver_settings(kwargs, field):
    with pytest.raises(ValueError, match=field):
        HalfCheetah(**kwargs)


def test_docstring_examples(fns):
    # Runs after the fixtures compiled the same programs, so the persistent
    # compilation cache serves the examples' jit calls.
    result = doctest.testmod(
        cheetah_module, extraglobs={"jax": jax, "jnp": jnp}, raise_on_error=False
    )
    assert result.attempted > 0 and result.failed == 0
