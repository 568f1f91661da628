"""The octopus arm in Gymnasium: the checker passes, and it is the JAX env step by step.

One environment (episodes cut after ``MAX_STEPS`` so that a test sees the
time limit) is compiled once for the module. The reference is the JAX
environment called directly, unjitted, with the key schedule the wrapper
documents (acerjax/gym/env.py): equal to float rounding (``TIGHT``). The
vector version is checked step by step against the jitted JAX environment,
one copy at a time, under the auto-reset wrapper (``BATCH``).
"""

import os
import pathlib
import subprocess
import sys

import jax
import numpy as np
import pytest

gymnasium = pytest.importorskip("gymnasium")
from gymnasium.utils.env_checker import check_env  # noqa: E402

import acerjax.gym  # noqa: E402, F401  (registers the ids)
from acerjax.envs import AutoResetWrapper, OctopusArm  # noqa: E402
from acerjax.envs.octopus import OctopusParams  # noqa: E402

MAX_STEPS = 6
PARAMS = OctopusParams(max_steps=MAX_STEPS)
TIGHT = {"rtol": 1e-5, "atol": 1e-6}
BATCH = {"rtol": 1e-4, "atol": 1e-5}  # one vmapped float32 step
REPO = pathlib.Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def env():
    return gymnasium.make(
        "acerjax/OctopusArm-v0", params=PARAMS, render_mode="rgb_array"
    )


def _reference(seed, actions):
    """``(obs, reward, terminated, truncated)`` of each step, from the JAX env."""
    jax_env = OctopusArm()
    key, k = jax.random.split(jax.random.key(seed))
    obs, state = jax_env.reset(k, PARAMS)
    out = [(obs, None, None, None)]
    for a in actions:
        key, k = jax.random.split(key)
        obs, state, reward, terminated, truncated, _ = jax_env.step(k, state, a, PARAMS)
        out.append((obs, reward, terminated, truncated))
    return out


def test_spaces_are_the_jax_envs(env):
    assert env.observation_space.shape == (OctopusArm().observation_size,)
    assert env.observation_space.dtype == np.float32
    assert env.action_space == gymnasium.spaces.Discrete(6)
    spec = gymnasium.spec("acerjax/OctopusArm-v0")
    assert spec.entry_point == "acerjax.gym.envs:OctopusArmEnv"
    assert spec.vector_entry_point == "acerjax.gym.envs:OctopusArmVectorEnv"


def test_passes_gymnasiums_checker(env):
    check_env(env.unwrapped)  # spaces, seeding determinism, render, dtypes


def test_steps_equal_the_jax_env_and_the_episode_is_cut(env):
    actions = [0, 3, 5, 1, 2, 4]  # MAX_STEPS of them: the last one truncates
    want = _reference(11, actions)
    obs, info = env.reset(seed=11)
    assert info == {} and obs.dtype == np.float32
    np.testing.assert_allclose(obs, want[0][0], **TIGHT)
    for a, (w_obs, w_reward, w_term, w_trunc) in zip(actions, want[1:], strict=True):
        obs, reward, terminated, truncated, info = env.step(np.int64(a))
        assert isinstance(obs, np.ndarray) and isinstance(reward, float)
        np.testing.assert_allclose(obs, w_obs, **TIGHT)
        assert reward == pytest.approx(float(w_reward), rel=1e-5, abs=1e-6)
        assert (terminated, truncated) == (bool(w_term), bool(w_trunc))
        assert set(info) == {"success", "distance", "nonfinite"}
    assert truncated and not terminated  # the JAX env's own time limit


def test_seeding_follows_gymnasium(env):
    first, _ = env.reset(seed=5)
    again, _ = env.reset(seed=5)
    np.testing.assert_array_equal(first, again)  # the same seed, the same start
    following, _ = env.reset()  # no seed: the stream goes on
    other, _ = env.reset(seed=6)
    assert not np.array_equal(first, following)
    assert not np.array_equal(first, other)


def test_renders_through_the_octopus_renderer(env):
    from acerjax.envs.octopus.render import render_frame

    env.reset(seed=0)
    env.step(1)
    frame = env.render()
    state = env.unwrapped.state
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    np.testing.assert_array_equal(frame, render_frame(state.positions, state.goal))


def test_vector_env_steps_the_batch_as_auto_reset_jax_envs():
    n, seed, steps = 2, 2, MAX_STEPS + 2  # past one time limit
    envs = gymnasium.make_vec(
        "acerjax/OctopusArm-v0",
        num_envs=n,
        vectorization_mode="vector_entry_point",
        params=PARAMS,
    )
    assert envs.metadata["autoreset_mode"] == gymnasium.vector.AutoresetMode.SAME_STEP
    assert envs.observation_space.shape == (n, 12)
    actions = np.random.default_rng(0).integers(0, 6, (steps, n))
    obs, _ = envs.reset(seed=seed)
    # Sub-env i: its own stream, the JAX env under the auto-reset wrapper,
    # jitted one environment at a time. Each step of the batch is compared
    # with the reference's step from the batch's state before it: the arm
    # amplifies rounding (a vmapped step rounds a few 1e-5 apart; steps later
    # that is 1e-2), so trajectories are compared transition by transition.
    wrapped = AutoResetWrapper(OctopusArm(), batch_axis=None)
    reset, step = jax.jit(wrapped.reset), jax.jit(wrapped.step)
    keys = list(jax.random.split(jax.random.key(seed), n))
    for i in range(n):
        keys[i], k = jax.random.split(keys[i])
        np.testing.assert_allclose(obs[i], reset(k, PARAMS)[0], **TIGHT)
    ended = 0
    for t in range(steps):
        before = envs.unwrapped.state
        obs, reward, terminated, truncated, info = envs.step(actions[t])
        for i in range(n):
            keys[i], k = jax.random.split(keys[i])
            state_i = jax.tree.map(lambda x, i=i: x[i], before)
            r_obs, _, r_rew, r_term, r_trunc, r_info = step(
                k, state_i, actions[t, i], PARAMS
            )
            np.testing.assert_allclose(obs[i], r_obs, **BATCH)
            assert reward[i] == pytest.approx(float(r_rew), rel=1e-4, abs=1e-5)
            assert (terminated[i], truncated[i]) == (bool(r_term), bool(r_trunc))
            if r_term or r_trunc:
                assert info["_final_obs"][i]
                np.testing.assert_allclose(
                    info["final_obs"][i], r_info["next_obs"], **BATCH
                )
                ended += 1
    assert ended >= n  # every sub-env went through its time limit once


def test_module_prefixed_id_registers_without_an_import():
    code = (
        "import gymnasium; "
        "env = gymnasium.make('acerjax.gym:acerjax/PaperHalfCheetah-v0'); "
        "print(env.spec.id, env.observation_space.dtype, env.action_space.shape)"
    )
    proc = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        env=dict(os.environ, JAX_PLATFORMS="cpu"),
        cwd=REPO,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout.split() == ["acerjax/PaperHalfCheetah-v0", "float64", "(6,)"]


def test_a_missing_gymnasium_names_the_extra():
    code = "import sys; sys.modules['gymnasium'] = None; import acerjax.gym"
    proc = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        env=dict(os.environ, JAX_PLATFORMS="cpu"),
        cwd=REPO,
        timeout=300,
    )
    assert proc.returncode != 0
    assert "pip install 'acerjax[gymnasium]'" in proc.stderr.splitlines()[-1]
