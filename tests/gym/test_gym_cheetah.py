"""The paper half-cheetah in Gymnasium: checker, float64, equal to the JAX env.

Its physics takes about a minute to compile on a CPU, so the module builds
one environment (episodes cut after ``MAX_STEPS``) and one jitted reference:
the JAX environment's own ``step`` under ``jax.enable_x64``, with the key
schedule the wrapper documents (acerjax/gym/env.py).
"""

import jax
import numpy as np
import pytest

gymnasium = pytest.importorskip("gymnasium")
from gymnasium.utils.env_checker import check_env  # noqa: E402

import acerjax.gym  # noqa: E402, F401  (registers the ids)
from acerjax.envs import PaperHalfCheetah  # noqa: E402

MAX_STEPS = 3


@pytest.fixture(scope="module")
def env():
    return gymnasium.make(
        "acerjax/PaperHalfCheetah-v0", max_steps=MAX_STEPS, render_mode="rgb_array"
    )


def test_passes_gymnasiums_checker_in_float64(env):
    assert env.observation_space.dtype == np.float64
    assert env.action_space == gymnasium.spaces.Box(-1.0, 1.0, (6,), np.float64)
    check_env(env.unwrapped)


def test_steps_equal_the_jax_env_and_the_episode_is_cut(env):
    actions = np.random.default_rng(1).uniform(-1, 1, (MAX_STEPS, 6))
    with jax.enable_x64(True):
        jax_env = PaperHalfCheetah(max_steps=MAX_STEPS)
        params = jax_env.default_params
        key, k = jax.random.split(jax.random.key(4))
        want_obs, state = jax.jit(jax_env.reset)(k, params)
        step = jax.jit(jax_env.step)
    obs, _ = env.reset(seed=4)
    np.testing.assert_allclose(obs, want_obs, rtol=1e-12, atol=1e-12)
    for a in actions:
        with jax.enable_x64(True):
            key, k = jax.random.split(key)
            want_obs, state, want_r, want_term, want_trunc, _ = step(
                k, state, a, params
            )
        obs, reward, terminated, truncated, info = env.step(a)
        assert obs.dtype == np.float64
        np.testing.assert_allclose(obs, want_obs, rtol=1e-12, atol=1e-12)
        assert reward == pytest.approx(float(want_r), rel=1e-12, abs=1e-12)
        assert (terminated, truncated) == (bool(want_term), bool(want_trunc))
    assert truncated and not terminated and "speed" in info
    # The process's own precision is left as it was.
    assert jax.numpy.zeros(()).dtype == np.float32


def test_renders_through_the_cheetah_renderer(env):
    from acerjax.envs.paper_cheetah.render import render_frame

    env.reset(seed=0)
    env.step(np.zeros(6))
    walker = env.unwrapped.state.walker
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.shape[2] == 3
    np.testing.assert_array_equal(frame, render_frame(walker.pos, walker.is_standing))
