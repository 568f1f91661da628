"""``PaperHalfCheetah``: the environment contract, float64, vmap, and dotRL's steps.

The recorded sequences (tests/data/halfcheetah_dotrl) give the start pose,
one step from recorded states (observation and reward of the next row, clip
penalty included) and a whole zero-action episode; the rest checks the
contract: reset, ``vmap`` over states and params equal to a loop, the −5 m
shift, truncation, and random-action steps without a bad state. The physics
compiles slowly (about a minute per program on a 2-core CPU), so the module
compiles two: ``step`` (one environment) and ``batch_step`` (``B``
environments, each with its own params); every test uses one of them.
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
B = 8  # the batch of every batched test: one compiled program


@pytest.fixture(scope="module")
def env():
    return PaperHalfCheetah()


@pytest.fixture(scope="module")
def step(env):
    return jax.jit(env.step)


@pytest.fixture(scope="module")
def batch_step(env):
    """``step`` over ``B`` states, actions and params."""
    return jax.jit(jax.vmap(env.step, in_axes=(None, 0, 0, 0)))


def _stack(tree, n=B):
    return jax.tree.map(lambda x: jnp.stack([jnp.asarray(x)] * n), tree)


def _take(tree, index):
    return jax.tree.map(lambda x: x[index], tree)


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


@pytest.mark.parametrize(
    "change, field",
    [
        (dict(max_steps=0), "PaperCheetahParams.max_steps"),
        (dict(success_speed=np.nan), "PaperCheetahParams.success_speed"),
        ("crush", "PaperCheetahParams.reward.crush_penalty"),
        ("kp", "ControlParams.kp"),
    ],
)
def test_bad_params_are_refused_naming_the_field(env, change, field):
    params = env.default_params
    if change == "crush":
        params = params.replace(reward=params.reward.replace(crush_penalty=-3.0))
    elif change == "kp":
        params = params.replace(control=params.control.replace(kp=np.inf))
    else:
        params = params.replace(**change)
    with pytest.raises(ValueError, match=field):
        env.reset(jax.random.key(0), params)


@pytest.mark.parametrize("name", SEQUENCES)
def test_one_step_from_recorded_states(env, batch_step, name):
    # Teacher forcing through the environment: obs and reward of row t + 1,
    # the reward with the physics' sub-step clip penalty. B rows per
    # sequence, the most clipped steps and evenly spaced ones (the physics'
    # own tests step all 3500 recorded states).
    seq, states = _recorded_states(env, name)
    params = env.default_params
    # The clip penalty of each step: the recorded reward minus its terms.
    terms = jax.vmap(reward_terms, in_axes=(0, None))(states.walker, params.reward)
    no_clip = jax.vmap(lambda t: t.total(jnp.float64(0), jnp.bool_(False)))(terms)
    clip = seq.rewards - np.asarray(no_clip)[1:]
    rows = np.concatenate([np.argsort(clip)[: B // 2], np.arange(B // 2) * 120 + 7])
    obs, _, reward, terminated, truncated, info = batch_step(
        jax.random.key(0),
        _take(states, rows),
        jnp.asarray(seq.actions[rows]),
        _stack(params),
    )
    # The port's tolerance (docs/paper_cheetah_dynamics.md) is 1e-9.
    np.testing.assert_allclose(_raw(obs), seq.obs[rows + 1], rtol=0, atol=1e-9)
    np.testing.assert_allclose(reward, seq.rewards[rows], rtol=0, atol=1e-9)
    np.testing.assert_allclose(info["clip_penalty"], clip[rows], rtol=0, atol=1e-9)
    # The CSV's forward_speed: the trunk's speed of the next recorded state.
    speed = np.asarray(terms.speed)[rows + 1]
    np.testing.assert_allclose(info["forward_speed"], speed, rtol=0, atol=1e-9)
    assert not np.any(terminated) and not np.any(truncated)
    assert not np.any(info["capped"])


def test_truncation_after_max_steps(env, step):
    params = env.default_params.replace(max_steps=3)
    _, state = env.reset(jax.random.key(0), params)
    truncated = []
    for _ in range(4):
        _, state, _, terminated, trunc, _ = step(
            jax.random.key(0), state, jnp.zeros(6), params
        )
        assert not bool(terminated)
        truncated.append(bool(trunc))
    # The step that reaches max_steps (and, without a reset, those after it).
    assert truncated == [False, False, True, True] and int(state.time) == 4


def test_vmap_equals_a_loop(env, step, batch_step):
    # B recorded states (different contacts), two steps of different actions,
    # some beyond [-1, 1] (clipped and penalised inside the step), and the
    # last learner's params with 1-step episodes and no touch penalty.
    _, states = _recorded_states(env, "random_s1")
    states = _take(states, jnp.arange(B) * 60 + 15)
    actions = np.random.default_rng(0).uniform(-1.5, 1.5, size=(2, B, 6))
    params = _stack(env.default_params)
    params = params.replace(
        max_steps=params.max_steps.at[-1].set(1),
        reward=params.reward.replace(
            touch_penalty=params.reward.touch_penalty.at[-1].set(0.0)
        ),
    )
    key = jax.random.key(0)
    singles = [_take(states, i) for i in range(B)]
    for t in range(2):
        batched = batch_step(key, states, jnp.asarray(actions[t]), params)
        for i in range(B):
            single = step(key, singles[i], jnp.asarray(actions[t, i]), _take(params, i))
            got = _take(batched, i)
            for a, b in zip(jax.tree.leaves(got), jax.tree.leaves(single), strict=True):
                # Equal to rounding: XLA fuses the batched program differently.
                np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)
            singles[i] = single[1]
        states = batched[1]
    assert np.asarray(batched[4]).tolist() == [False] * (B - 1) + [True]


def test_touch_penalty_is_a_param(env, batch_step):
    # The same state and action with touch_penalty 1 and 0 differ by exactly
    # the touch terms: the params reach the reward learner by learner.
    seq, states = _recorded_states(env, "smooth_a")
    params = env.default_params
    terms = jax.vmap(reward_terms, in_axes=(0, None))(states.walker, params.reward)
    t = int(np.argmin(np.sum(terms.touch, axis=0)[1:]))  # lowest after actions[t]
    pair = _stack(params)
    # .at[].set keeps the leaves' types: the same compiled batch_step.
    weight = pair.reward.touch_penalty.at[1::2].set(0.0)
    pair = pair.replace(reward=pair.reward.replace(touch_penalty=weight))
    _, new_states, reward, _, _, _ = batch_step(
        jax.random.key(0),
        _stack(_take(states, t)),
        _stack(jnp.asarray(seq.actions[t])),
        pair,
    )
    np.testing.assert_array_equal(new_states.walker.pos[0], new_states.walker.pos[1])
    touch = sum(reward_terms(_take(new_states.walker, 0), params.reward).touch)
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
        action = jnp.full(6, 0.3 * (t - 1), jnp.float64)  # not weak: no recompile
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


def test_random_actions_stay_good(env, batch_step):
    # U(-1, 1) actions (the recorded random sequences' distribution) from B
    # recorded states of different sequences: no bad state, no capped loop.
    # (The 10⁵-step run is experiments/bench_paper_cheetah.py --long.)
    seqs = [load_sequence(n) for n in SEQUENCES]
    walkers = [state_from_internal(s.internal[250], s.internal_names) for s in seqs]
    walkers = jax.tree.map(lambda *x: jnp.stack(x), *(walkers + walkers[:1]))
    _, states = jax.vmap(env.reset_to)(walkers)
    params = _stack(env.default_params)
    rng = np.random.default_rng(3)
    for _ in range(20):
        actions = jnp.asarray(rng.uniform(-1.0, 1.0, size=(B, 6)))
        obs, states, reward, terminated, _, info = batch_step(
            jax.random.key(0), states, actions, params
        )
        assert np.isfinite(obs).all() and np.isfinite(reward).all()
        assert not np.any(terminated) and not np.any(info["capped"])
    assert np.abs(np.asarray(obs)).max() < 1e3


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
