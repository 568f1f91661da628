"""``PaperHalfCheetah``: the environment contract, float64, vmap, and dotRL's steps.

The recorded sequences (tests/data/halfcheetah_dotrl) give the start pose,
one step from every recorded state (observation and reward of the next
row, clip penalty included) and a whole zero-action episode; the rest checks
the contract: reset, ``vmap`` over states and over params equal to a loop,
the −5 m shift, truncation, and 10⁵ random-action steps without a bad state.
All functions are jitted once per module (fixtures) and shared.
"""

from __future__ import annotations

import os
import pathlib
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from golden import SEQUENCES, load_sequence

from acerjax.envs import PaperHalfCheetah
from acerjax.envs.paper_cheetah import reward_terms
from acerjax.envs.paper_cheetah.observation import OBS_MEAN, OBS_STD
from acerjax.envs.paper_cheetah.walker import state_from_internal

REPO = pathlib.Path(__file__).resolve().parents[3]


@pytest.fixture(scope="module", autouse=True)
def x64():
    with jax.enable_x64(True):
        yield


@pytest.fixture(scope="module")
def env():
    return PaperHalfCheetah()


@pytest.fixture(scope="module")
def step(env):
    return jax.jit(env.step)


@pytest.fixture(scope="module")
def batch_step(env):
    """``step`` over a batch of states and actions, one params."""
    return jax.jit(jax.vmap(env.step, in_axes=(None, 0, 0, None)))


def _raw(obs):
    return np.asarray(obs) * OBS_STD + OBS_MEAN


def _recorded_states(env, name):
    seq = load_sequence(name)
    walkers = state_from_internal(seq.internal, seq.internal_names)
    _, states = jax.vmap(env.reset_to)(walkers)
    return seq, states


def test_reset_is_dotrls_start(env):
    params = env.default_params
    obs, state = jax.jit(env.reset)(jax.random.key(0), params)
    obs_other, _ = jax.jit(env.reset)(jax.random.key(1), params)
    start = load_sequence("zero_a")  # row 0: StartEpisode's pose
    assert obs.shape == (31,) and obs.dtype == jnp.float64
    np.testing.assert_array_equal(obs, obs_other)  # deterministic start
    np.testing.assert_allclose(_raw(obs), start.obs[0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(state.walker.pos, start.block("pos")[0], atol=1e-15)
    assert int(state.time) == 0 and float(state.x_shift) == 0.0
    assert env.observation_size == 31 and env.action_space.dim == 6


def test_float64_is_required():
    with jax.enable_x64(False), pytest.raises(RuntimeError, match="jax_enable_x64"):
        PaperHalfCheetah()
    env = PaperHalfCheetah()
    params = env.default_params
    _, state = env.reset(jax.random.key(0), params)
    # A clear error before tracing, not a dtype mismatch deep inside.
    with jax.enable_x64(False), pytest.raises(RuntimeError, match="jax_enable_x64"):
        jax.jit(env.step).lower(jax.random.key(0), state, jnp.zeros(6), params)
    with pytest.raises(ValueError, match="max_steps"):
        PaperHalfCheetah(max_steps=0)


@pytest.mark.parametrize("name", SEQUENCES)
def test_one_step_from_each_recorded_state(env, batch_step, name):
    # Teacher forcing through the environment: obs and reward of row t + 1,
    # the reward with the physics' sub-step clip penalty.
    seq, states = _recorded_states(env, name)
    first = jax.tree.map(lambda x: x[:-1], states)
    keys = jax.random.split(jax.random.key(0), 500)
    obs, _, reward, terminated, truncated, info = batch_step(
        keys[0], first, jnp.asarray(seq.actions), env.default_params
    )
    obs_err = np.abs(_raw(obs) - seq.obs[1:]).max(axis=1)
    reward_err = np.abs(np.asarray(reward) - seq.rewards)
    # The port's tolerance (docs/paper_cheetah_dynamics.md): 1e-9 on all but a
    # few steps whose event timing differs in the last bits.
    assert np.mean(obs_err <= 1e-9) >= 0.99, np.flatnonzero(obs_err > 1e-9)
    assert np.mean(reward_err <= 1e-9) >= 0.99, np.flatnonzero(reward_err > 1e-9)
    assert not np.any(terminated) and not np.any(truncated)
    assert not np.any(info["capped"])


def test_zero_action_episode_is_dotrls(env, step):
    # zero_a from the start pose: the return over the whole 500-step episode
    # (sequences.json) and truncation on its last step only.
    seq = load_sequence("zero_a")
    params = env.default_params
    rollout = jax.jit(
        lambda state: jax.lax.scan(
            lambda s, a: (lambda out: (out[1], out[2:5]))(
                env.step(jax.random.key(0), s, a, params)
            ),
            state,
            jnp.zeros((500, 6)),
        )
    )
    _, state = env.reset(jax.random.key(0), params)
    _, (rewards, terminated, truncated) = rollout(state)
    np.testing.assert_allclose(rewards.sum(), seq.stats["return_sum"], rtol=1e-9)
    assert not np.any(terminated)
    assert np.flatnonzero(truncated).tolist() == [499]


def test_vmap_equals_a_loop(env, step, batch_step):
    # Four recorded states (different contacts), three steps of different
    # actions, some beyond [-1, 1] (clipped and penalised inside the step).
    _, states = _recorded_states(env, "random_s1")
    states = jax.tree.map(lambda x: x[jnp.array([100, 200, 300, 400])], states)
    actions = np.random.default_rng(0).uniform(-1.5, 1.5, size=(3, 4, 6))
    params = env.default_params
    key = jax.random.key(0)
    loop_states = [jax.tree.map(lambda x, i=i: x[i], states) for i in range(4)]
    for t in range(3):
        batched = batch_step(key, states, jnp.asarray(actions[t]), params)
        for i in range(4):
            single = step(key, loop_states[i], jnp.asarray(actions[t, i]), params)
            got = jax.tree.map(lambda x, i=i: x[i], batched)
            for a, b in zip(jax.tree.leaves(got), jax.tree.leaves(single), strict=True):
                np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)
            loop_states[i] = single[1]
        states = batched[1]


def test_vmap_over_params(env):
    # Two learners' params: no touch penalty and a 1-step episode for the
    # second. Its reward differs by exactly the touch terms.
    params = env.default_params
    pair = jax.tree.map(lambda x: jnp.stack([jnp.asarray(x)] * 2), params)
    pair = pair.replace(
        max_steps=jnp.array([500, 1]),
        reward=pair.reward.replace(touch_penalty=jnp.array([1.0, 0.0])),
    )
    assert len(jax.tree.leaves(params)) == len(jax.tree.leaves(pair)) > 5
    seq, states = _recorded_states(env, "smooth_a")
    touch = jax.vmap(reward_terms, in_axes=(0, None))(states.walker, params.reward)
    t = int(np.argmin(np.sum(touch.touch, axis=0)[1:]))  # after actions[t]
    state = jax.tree.map(lambda x: x[t], states)
    action = jnp.asarray(seq.actions[t])
    out = jax.jit(jax.vmap(env.step, in_axes=(None, None, None, 0)))(
        jax.random.key(0), state, action, pair
    )
    _, new_states, reward, _, truncated, _ = out
    assert truncated.tolist() == [False, True]
    np.testing.assert_array_equal(new_states.walker.pos[0], new_states.walker.pos[1])
    walker = jax.tree.map(lambda x: x[0], new_states.walker)
    touch = sum(reward_terms(walker, params.reward).touch)
    assert float(touch) < -1e-3  # a joint close to the ground
    np.testing.assert_allclose(reward[0] - reward[1], touch, atol=1e-12)


def test_shift_moves_x_only(env, step):
    # Shifting on every step (shift_at = -inf) changes no observation or
    # reward, moves x by -5 m per step, and keeps the unwrapped distance.
    params = env.default_params
    always = params.replace(shift_at=-np.inf)
    _, state = env.reset(jax.random.key(0), params)
    shifted = state
    for t in range(3):
        action = jnp.full(6, 0.3 * (t - 1))
        out = step(jax.random.key(0), state, action, params)
        out_shifted = step(jax.random.key(0), shifted, action, always)
        np.testing.assert_allclose(out_shifted[0], out[0], atol=1e-12)
        np.testing.assert_allclose(out_shifted[2], out[2], atol=1e-12)
        np.testing.assert_allclose(out_shifted[5]["distance"], out[5]["distance"])
        state, shifted = out[1], out_shifted[1]
    assert float(shifted.x_shift) == -15.0
    np.testing.assert_allclose(
        shifted.walker.pos[:, 0], state.walker.pos[:, 0] - 15.0, atol=1e-12
    )


def test_success_is_the_mean_speed(env, step):
    params = env.default_params
    _, state = env.reset(jax.random.key(0), params)
    out = step(jax.random.key(0), state, jnp.zeros(6), params)
    speed = float(out[5]["distance"]) / 0.02
    assert not bool(out[5]["success"])  # falling onto its paws: no run
    low = params.replace(success_speed=speed - 1e-9)
    assert bool(step(jax.random.key(0), state, jnp.zeros(6), low)[5]["success"])


def test_random_actions_for_1e5_steps(env):
    # 200 environments x 500 steps (one whole episode each) of U(-1, 1)
    # actions, the recorded random sequences' distribution: no bad state.
    batch, steps = 200, 500
    params = env.default_params
    step = jax.vmap(env.step, in_axes=(None, 0, 0, None))

    def env_step(carry, key):
        states, worst = carry
        actions = jax.random.uniform(key, (batch, 6), jnp.float64, -1.0, 1.0)
        obs, states, reward, terminated, truncated, info = step(
            key, states, actions, params
        )
        finite = jnp.isfinite(obs).all() & jnp.isfinite(reward).all()
        worst = {
            "bad": worst["bad"] + terminated.sum() + (~finite).astype(jnp.int32),
            "capped": worst["capped"] + info["capped"].sum(),
            "truncated": worst["truncated"] + truncated.sum(),
            "max_abs_obs": jnp.maximum(worst["max_abs_obs"], jnp.abs(obs).max()),
        }
        return (states, worst), None

    @jax.jit
    def run(key):
        keys = jax.random.split(key, batch)
        _, states = jax.vmap(env.reset, in_axes=(0, None))(keys, params)
        worst = {
            "bad": jnp.int32(0),
            "capped": jnp.int32(0),
            "truncated": jnp.int32(0),
            "max_abs_obs": jnp.float64(0),
        }
        (states, worst), _ = jax.lax.scan(
            env_step, (states, worst), jax.random.split(key, steps)
        )
        return states, worst

    states, worst = jax.device_get(run(jax.random.key(7)))
    assert worst["bad"] == 0 and worst["capped"] == 0, worst
    assert worst["truncated"] == batch  # every episode ended on step 500
    assert np.isfinite(states.walker.pos).all()
    assert worst["max_abs_obs"] < 1e3


def test_cheetah_script_runs_the_paper_env(tmp_path):
    # experiments/cheetah.py --env paper end to end, tiny: three 20-step
    # episodes per learner, fixed point and one constant. A subprocess, since
    # the script turns on jax_enable_x64 for its whole process.
    env = dict(
        os.environ,
        JAX_PLATFORMS="cpu",
        PYTHONPATH=str(REPO),
        # The tests' persistent compilation cache (tests/conftest.py).
        JAX_COMPILATION_CACHE_DIR=jax.config.jax_compilation_cache_dir,
        JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0.2",
    )
    out = tmp_path / "run"
    cmd = [
        sys.executable,
        "experiments/cheetah.py",
        "--env",
        "paper",
        "--episode-steps",
        "20",
        "--env-steps",
        "60",
        "--chunk-steps",
        "30",
        "--seeds",
        "1",
        "--constants",
        "1e-5",
        "--comp-steps",
        "2",
        "--buffer-size",
        "200",
        "--no-progress",
        "--out",
        str(out),
    ]
    proc = subprocess.run(
        cmd, capture_output=True, text=True, cwd=REPO, env=env, timeout=600
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    csv = (out / "paper_cheetah_curves.csv").read_text().splitlines()
    header, rows = csv[0].split(","), [r.split(",") for r in csv[1:]]
    assert {"setting", "episode", "return", "reward_per_step"} <= set(header)
    settings = {r[header.index("setting")] for r in rows}
    assert settings == {"fixed_point", "const_1e-05"} and len(rows) == 6
    lengths = {int(r[header.index("length")]) for r in rows}
    assert lengths == {20}
    assert any((out / "figures").glob("*.png"))
    assert "curves:" in proc.stdout


def test_preset_is_section_6_2_on_this_env():
    from acerjax.acer import paper_half_cheetah_preset

    config = paper_half_cheetah_preset(comp_steps=5)
    assert isinstance(config.env, PaperHalfCheetah) and config.comp_steps == 5
    assert (config.actor_hidden, config.critic_hidden, config.k_max) == (160, 160, 87)
    assert (config.buffer_size, config.num_env_steps) == (100_000, 875_000)
    assert config.env.default_params.max_steps == 500
    h = config.hparams
    assert (h.gamma, h.alpha, h.rho, h.b) == (0.99, 0.99, 0.9, 2.0)
    assert (h.actor_fixed_point.alpha0, h.critic_fixed_point.alpha0) == (0.2, 0.3)
    # σ = 5 and the penalty 1e-3 Σ max{0, |μ| − 30}² on the ±30 scale, / 30.
    assert (h.sigma, h.penalty_coef, h.penalty_bound) == (5 / 30, 0.9, 1.0)


def test_cheetah_script_names_the_mjx_time_scales():
    import importlib.util

    from acerjax.envs.cheetah import TIME_SCALES

    spec = importlib.util.spec_from_file_location(
        "cheetah_script", REPO / "experiments" / "cheetah.py"
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    assert set(module.TIME_SCALE_NAMES) == set(TIME_SCALES)
    args = module.SCRIPT.parser().parse_args(["--env", "paper", "--time-scale", "brax"])
    with pytest.raises(ValueError, match="--time-scale: applies to --env mjx only"):
        module.build_config(args, module.SIZES["small"])
