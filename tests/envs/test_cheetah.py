"""Tests of the half-cheetah against brax and of its two physics engines.

The independent references: brax 0.14.2's own ``halfcheetah`` env (``reset``
and ``step`` called directly, with the action clipped by hand) for the MJX
backend, and MJX for MuJoCo's C engine. Steps are compared one at a time from
the *same* state: the random-action half-cheetah is chaotic, so whole
trajectories of two differently compiled programs drift apart from float32
rounding alone. MJX compiles slowly on CPU, so every jitted function is built
once per module.
"""

import doctest

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import acerjax.envs.cheetah as cheetah_module
import acerjax.envs.cheetah_c as cheetah_c_module
import acerjax.envs.cheetah_model as cheetah_model_module
from acerjax.envs.base import BoxActions, Environment
from acerjax.envs.cheetah import (
    DIVERGED_OBS,
    TIME_SCALES,
    HalfCheetah,
    HalfCheetahParams,
    HalfCheetahState,
    resolve_backend,
)

N_STEPS = 12  # long enough for the feet to reach the ground (contacts)
N_ENVS = 3
# One-step agreement, measured over 150 random-action steps of 8 envs:
# MJX here vs brax's MJX, max |d obs| 1.7e-5 (float32 rounding of differently
# fused programs); C engine (float64) vs MJX (float32), max 2.3e-3, 99th
# percentile 2.7e-4, reward 4e-5; obs change per step ~15 (median).
BRAX_ATOL = 1e-4
C_ATOL = 1e-2


@pytest.fixture(scope="module")
def brax_envs():
    from brax import envs  # the test extra includes brax (acerjax[mjx])

    return {
        fs: envs.get_environment("halfcheetah", backend="mjx", n_frames=fs)
        for fs in (5, 2)
    }


@pytest.fixture(scope="module")
def env():
    return HalfCheetah(backend="jax")


@pytest.fixture(scope="module")
def c_env():
    return HalfCheetah(backend="c")


@pytest.fixture(scope="module")
def fns(env, c_env):
    """Jitted environment functions, compiled once for the module."""
    return {
        "reset": jax.jit(env.reset),
        "step": jax.jit(env.step),
        "c_step": jax.jit(c_env.step),
    }


@pytest.fixture(scope="module")
def actions():
    """``[N_STEPS, 6]`` actions, partly outside [-1, 1] to exercise clipping."""
    return 2.0 * jax.random.uniform(
        jax.random.key(7), (N_STEPS, 6), minval=-1.0, maxval=1.0
    )


def _from_brax(brax_state, time=0):
    """Our state from brax's: what the physics carries between steps."""
    data = brax_state.pipeline_state
    return HalfCheetahState(
        qpos=data.qpos,
        qvel=data.qvel,
        qacc_warmstart=data.qacc_warmstart,
        x_position=data.xpos[1, 0],
        time=jnp.asarray(time, jnp.int32),
    )


def _trajectory(env, fns, key, n):
    """States of a default-solver rollout under random actions (MJX)."""
    params = env.default_params
    _, state = fns["reset"](key, params)
    acts = jax.random.uniform(key, (n, 6), minval=-1.0, maxval=1.0)
    states = []
    for t in range(n):
        states.append(state)
        state = fns["step"](jax.random.key(t), state, acts[t], params)[1]
    return states, acts


def test_interface(env):
    assert isinstance(env, Environment)
    assert env.observation_size == 17
    assert env.action_space == BoxActions(6, -1.0, 1.0)
    assert env.default_params.max_steps == 1000
    # brax's halfcheetah: 5 MuJoCo steps of 0.01 s per control step.
    assert env.frame_skip == 5 and env.dt == pytest.approx(0.05)
    assert env.backend == "jax"


def test_time_scales():
    paper, brax = TIME_SCALES["paper"], TIME_SCALES["brax"]
    # The paper: a control step every 0.02 s, 250-step episodes, 3500 of them.
    assert (paper.frame_skip, paper.max_steps, paper.episodes) == (2, 250, 3500)
    assert paper.dt == pytest.approx(0.02) and paper.env_steps == 875_000
    assert (brax.frame_skip, brax.max_steps) == (5, 1000)
    # Both budgets simulate the paper's 3500 x 250 x 0.02 s = 17 500 s.
    assert paper.simulated_seconds == pytest.approx(17_500)
    assert brax.simulated_seconds == pytest.approx(17_500)
    env = HalfCheetah.from_time_scale("paper", backend="c", ls_iterations=8)
    assert (env.frame_skip, env.default_params.max_steps) == (2, 250)
    assert env.dt == pytest.approx(0.02) and env.ls_iterations == 8
    with pytest.raises(ValueError, match="time scale"):
        HalfCheetah.from_time_scale("gym")


def test_model_is_braxs(brax_envs):
    """The embedded XML compiles to brax's model, array by array."""
    from brax.io import mjcf
    from etils import epath

    ours = cheetah_model_module.load_model()
    path = epath.resource_path("brax") / "envs/assets/half_cheetah.xml"
    theirs = mjcf.load_mjmodel(path)
    names = [n for n in dir(ours) if isinstance(getattr(ours, n), np.ndarray)]
    assert len(names) > 100
    for name in names:
        np.testing.assert_array_equal(getattr(ours, name), getattr(theirs, name))
    assert (ours.opt.iterations, ours.opt.ls_iterations) == (4, 50)


def test_reset_matches_brax(env, fns, brax_envs):
    key = jax.random.key(3)
    obs, state = fns["reset"](key, env.default_params)
    ref = jax.jit(brax_envs[5].reset)(key)
    np.testing.assert_array_equal(obs, ref.obs)
    want = _from_brax(ref)
    for field in ("qpos", "qvel", "qacc_warmstart", "x_position"):
        np.testing.assert_array_equal(getattr(state, field), getattr(want, field))
    assert int(state.time) == 0
    # Different keys give different initial poses (brax's reset noise).
    obs2, _ = fns["reset"](jax.random.key(4), env.default_params)
    assert not np.allclose(obs, obs2)


@pytest.mark.parametrize("frame_skip", [5, 2])
def test_steps_match_brax(env, fns, brax_envs, actions, frame_skip):
    """Each step from brax's state gives brax's obs, reward and next state."""
    brax_env = brax_envs[frame_skip]
    ours = env if frame_skip == 5 else HalfCheetah(frame_skip=2, backend="jax")
    step = fns["step"] if frame_skip == 5 else jax.jit(ours.step)
    brax_step = jax.jit(brax_env.step)
    params = ours.default_params
    ref = jax.jit(brax_env.reset)(jax.random.key(5))
    start_obs = ref.obs
    for t in range(N_STEPS):
        clipped = jnp.clip(actions[t], -1.0, 1.0)
        nxt = brax_step(ref, clipped)
        obs, state, reward, terminated, truncated, info = step(
            jax.random.key(t), _from_brax(ref, t), actions[t], params
        )
        np.testing.assert_allclose(obs, nxt.obs, rtol=0, atol=BRAX_ATOL)
        np.testing.assert_allclose(reward, nxt.reward, rtol=0, atol=BRAX_ATOL)
        np.testing.assert_allclose(
            info["forward_reward"], nxt.metrics["reward_run"], rtol=0, atol=BRAX_ATOL
        )
        # The CSV's forward_speed: Brax's x velocity (reward_run, weight 1).
        np.testing.assert_allclose(
            info["forward_speed"], nxt.metrics["x_velocity"], rtol=0, atol=BRAX_ATOL
        )
        np.testing.assert_allclose(
            info["ctrl_cost"], -nxt.metrics["reward_ctrl"], rtol=1e-6
        )
        want = _from_brax(nxt, t + 1)
        np.testing.assert_allclose(state.x_position, want.x_position, atol=BRAX_ATOL)
        # The warm start is an acceleration (up to ~1e3): compare relatively.
        np.testing.assert_allclose(
            state.qacc_warmstart, want.qacc_warmstart, rtol=1e-4, atol=1e-2
        )
        assert not terminated and not truncated and int(state.time) == t + 1
        ref = nxt
    # The cheetah actually moved (a frozen sim would match trivially).
    assert not np.allclose(obs, start_obs, atol=1e-2)


def test_frame_skip_is_the_control_interval():
    """One step of frame_skip=2 == two steps of frame_skip=1, reward at dt."""
    one, two = HalfCheetah(frame_skip=1, backend="c"), HalfCheetah(2, backend="c")
    assert (one.dt, two.dt) == (pytest.approx(0.01), pytest.approx(0.02))
    params = one.default_params
    _, state = one.reset(jax.random.key(0), params)
    action = jnp.linspace(-1.0, 1.0, 6)
    _, mid, r1, *_ = one.step(jax.random.key(0), state, action, params)
    obs1, end1, r2, *_ = one.step(jax.random.key(0), mid, action, params)
    obs2, end2, r, *_ = two.step(jax.random.key(0), state, action, params)
    # The C engine carries float32 between control steps: equal to rounding.
    np.testing.assert_allclose(obs2, obs1, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(end2.x_position, end1.x_position, atol=1e-6)
    # The reward at dt = 0.02 is the mean of the two rewards at 0.01.
    np.testing.assert_allclose(r, 0.5 * (r1 + r2), rtol=1e-4, atol=1e-4)
    assert int(end2.time) == 1 and int(end1.time) == 2
    # ... and not one MuJoCo step (a frame_skip that was ignored).
    assert not np.allclose(obs2, one.step(jax.random.key(0), state, action, params)[0])


def test_c_engine_matches_mjx(env, fns):
    """C engine == MJX per step, from the states of an MJX trajectory."""
    states, acts = _trajectory(env, fns, jax.random.key(11), N_STEPS)
    params = env.default_params
    fast_step = jax.jit(
        HalfCheetah(solver_iterations=1, ls_iterations=4, backend="c").step
    )
    worst, worst_fast = 0.0, 0.0
    for t, state in enumerate(states):
        key = jax.random.key(t)
        obs, new, reward, _, _, info = fns["step"](key, state, acts[t], params)
        c_obs, c_new, c_reward, _, _, c_info = fns["c_step"](
            key, state, acts[t], params
        )
        np.testing.assert_allclose(c_obs, obs, rtol=0, atol=C_ATOL)
        np.testing.assert_allclose(c_reward, reward, rtol=0, atol=C_ATOL)
        np.testing.assert_allclose(c_new.x_position, new.x_position, atol=C_ATOL)
        np.testing.assert_allclose(
            c_new.qacc_warmstart, new.qacc_warmstart, rtol=1e-2, atol=1.0
        )
        assert bool(c_info["diverged"]) == bool(info["diverged"])
        worst = max(worst, float(np.abs(c_obs - obs).max()))
        fast_obs = fast_step(key, state, acts[t], params)[0]
        worst_fast = max(worst_fast, float(np.abs(fast_obs - obs).max()))
    # The tolerance tells solvers apart: 1 iteration / 4 line-search steps
    # (another physics) misses it, the same solver in float64 does not.
    assert worst < C_ATOL < worst_fast


def test_auto_backend_is_c_on_cpu():
    assert jax.default_backend() == "cpu"
    assert resolve_backend("auto") == "c" and HalfCheetah().backend == "c"
    assert resolve_backend("jax") == "jax"
    with pytest.raises(ValueError, match="backend"):
        HalfCheetah(backend="cuda")


def test_reset_and_step_shapes_dtypes(env, fns):
    params = env.default_params
    obs, state = fns["reset"](jax.random.key(0), params)
    assert obs.shape == (17,) and obs.dtype == jnp.float32
    assert state.time.shape == () and state.time.dtype == jnp.int32
    for step in (fns["step"], fns["c_step"]):
        out = step(jax.random.key(1), state, jnp.zeros(6), params)
        obs, new, reward, terminated, truncated, info = out
        assert obs.shape == (17,) and obs.dtype == jnp.float32
        assert reward.shape == () and reward.dtype == jnp.float32
        assert terminated.dtype == jnp.bool_ and truncated.dtype == jnp.bool_
        assert jax.tree.structure(new) == jax.tree.structure(state)
        for a, b in zip(jax.tree.leaves(new), jax.tree.leaves(state), strict=True):
            assert a.shape == b.shape and a.dtype == b.dtype
        assert set(info) == {
            "success",
            "forward_reward",
            "forward_speed",
            "ctrl_cost",
            "x_position",
            "diverged",
        }
        for k in ("success", "diverged"):
            assert info[k].shape == () and info[k].dtype == jnp.bool_ and not info[k]
        for k in ("forward_reward", "forward_speed", "ctrl_cost", "x_position"):
            assert info[k].shape == () and info[k].dtype == jnp.float32, k


def test_actions_are_clipped(env, fns):
    """An action outside [-1, 1] acts and costs like its clipped version."""
    params = env.default_params
    _, state = fns["reset"](jax.random.key(6), params)
    big = jnp.array([3.0, -2.5, 0.5, 1.5, -0.2, -4.0])
    clipped = jnp.clip(big, -1.0, 1.0)
    for step in (fns["step"], fns["c_step"]):
        out_big = step(jax.random.key(0), state, big, params)
        out_clipped = step(jax.random.key(0), state, clipped, params)
        for a, b in zip(
            jax.tree.leaves(out_big), jax.tree.leaves(out_clipped), strict=True
        ):
            np.testing.assert_array_equal(a, b)
        # Reference: the control cost on the clipped action, 0.1 * |a|^2.
        expected = 0.1 * float(np.sum(np.square(np.clip(np.asarray(big), -1, 1))))
        np.testing.assert_allclose(out_big[5]["ctrl_cost"], expected, rtol=1e-6)


@pytest.mark.parametrize("backend", ["jax", "c"])
def test_truncation_exactly_at_max_steps(env, fns, backend):
    max_steps = 3
    params = HalfCheetahParams(max_steps=max_steps)
    step = fns["step" if backend == "jax" else "c_step"]
    _, state = fns["reset"](jax.random.key(8), params)
    flags = []
    for t in range(max_steps + 1):
        _, state, _, terminated, truncated, info = step(
            jax.random.key(t), state, jnp.zeros(6), params
        )
        flags.append((bool(terminated), bool(truncated), bool(info["success"])))
    # Steps 1, 2: running; step 3 == max_steps: truncated; never terminal.
    assert flags[:max_steps] == [(False, False, False)] * 2 + [(False, True, False)]
    assert not flags[max_steps][0]
    # The paper preset's default episode is 250 steps.
    assert HalfCheetah.from_time_scale("paper").default_params.max_steps == 250


def test_diverged_flag(env, fns):
    """A blown-up state (absurd joint velocity) is flagged, a normal one not."""
    params = env.default_params
    _, state = fns["reset"](jax.random.key(12), params)
    for step in (fns["step"], fns["c_step"]):
        assert not step(jax.random.key(0), state, jnp.zeros(6), params)[5]["diverged"]
        # 1e6 rad/s on the back thigh: the next obs is far above DIVERGED_OBS
        # (or not finite), as after the 1-iteration solver's blow-ups.
        blown = state.replace(qvel=state.qvel.at[3].set(1e6))
        out = step(jax.random.key(0), blown, jnp.zeros(6), params)
        assert np.abs(np.nan_to_num(out[0], nan=np.inf)).max() > DIVERGED_OBS
        assert out[5]["diverged"]


@pytest.mark.parametrize("backend", ["jax", "c"])
def test_vmap_matches_loop(env, c_env, fns, actions, backend):
    """A batch of 3 learners stepped under vmap == each stepped alone."""
    ours = env if backend == "jax" else c_env
    step = fns["step" if backend == "jax" else "c_step"]
    params = jax.tree.map(lambda x: jnp.full((N_ENVS,), x), ours.default_params)
    keys = jax.random.split(jax.random.key(9), N_ENVS)
    batch_actions = jnp.stack([actions[0], -actions[1], 0.5 * actions[2]])
    obs_b, state_b = jax.jit(jax.vmap(ours.reset))(keys, params)
    step_keys = jax.random.split(jax.random.key(10), N_ENVS)
    out_b = jax.jit(jax.vmap(ours.step))(step_keys, state_b, batch_actions, params)
    assert out_b[0].shape == (N_ENVS, 17) and out_b[2].shape == (N_ENVS,)
    single = ours.default_params
    for i in range(N_ENVS):
        obs_i, state_i = fns["reset"](keys[i], single)
        np.testing.assert_allclose(obs_b[i], obs_i, rtol=1e-6, atol=1e-6)
        out_i = step(step_keys[i], state_i, batch_actions[i], single)
        for got, want in zip(
            jax.tree.leaves(jax.tree.map(lambda x, i=i: x[i], out_b)),
            jax.tree.leaves(out_i),
            strict=True,
        ):
            # vmap may reorder float reductions: equal up to float32 rounding.
            np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-4)
    assert not np.allclose(out_b[0][0], out_b[0][1])


def test_solver_settings(env, fns):
    assert (env.solver_iterations, env.ls_iterations) == (4, 50)  # the XML's
    fast = HalfCheetah(solver_iterations=1, ls_iterations=4, backend="jax")
    assert (fast.solver_iterations, fast.ls_iterations) == (1, 4)
    assert (fast.mj_model.opt.iterations, fast.mj_model.opt.ls_iterations) == (1, 4)
    assert HalfCheetah(ls_iterations=6).solver_iterations == 4  # one at a time
    # The compiled step really uses the model: once the feet touch the ground,
    # one solver iteration gives other physics.
    states, acts = _trajectory(env, fns, jax.random.key(11), N_STEPS)
    params, fast_step = env.default_params, jax.jit(fast.step)
    gap = max(
        float(
            np.abs(
                fns["step"](k, s, a, params)[0] - fast_step(k, s, a, params)[0]
            ).max()
        )
        for k, s, a in (
            (jax.random.key(0), s, a) for s, a in zip(states, acts, strict=True)
        )
    )
    assert gap > 1e-3


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"solver_iterations": 0}, "solver_iterations"),
        ({"ls_iterations": -1}, "ls_iterations"),
        ({"solver_iterations": 2.0}, "solver_iterations"),
        ({"frame_skip": 0}, "frame_skip"),
        ({"max_steps": True}, "max_steps"),
        ({"c_threads": 0}, "c_threads"),
    ],
)
def test_invalid_settings(kwargs, field):
    with pytest.raises(ValueError, match=field):
        HalfCheetah(**kwargs)


def test_docstring_examples(fns):
    # Runs after the fixtures compiled the same programs, so the persistent
    # compilation cache serves the examples' jit calls.
    for module in (cheetah_module, cheetah_c_module, cheetah_model_module):
        result = doctest.testmod(
            module, extraglobs={"jax": jax, "jnp": jnp}, raise_on_error=False
        )
        assert result.attempted > 0 and result.failed == 0, module.__name__


def test_step_checks_the_action_before_the_physics(env):
    # BoxActions.check runs first in step, so no state is needed to see it.
    with pytest.raises(ValueError, match=r"BoxActions\(dim=6.*shape \(6,\)"):
        env.step(jax.random.key(0), None, jnp.zeros(5), None)
    with pytest.raises(ValueError, match=r"BoxActions\(dim=6.*not finite"):
        env.step(jax.random.key(0), None, jnp.full(6, jnp.nan), None)


def test_under_jit_a_nan_action_is_flagged_as_diverged(env, fns):
    # Values are unknown while tracing: the NaN reaches MJX and the
    # non-finite observation is reported by info["diverged"].
    params = env.default_params
    _, state = fns["reset"](jax.random.key(12), params)
    nan = jnp.zeros(6).at[1].set(jnp.nan)
    assert fns["step"](jax.random.key(0), state, nan, params)[5]["diverged"]


def _run_batch(env, state, acts):
    """Every step's outputs of ``jit(vmap(env.step))`` over ``acts [T, B, 6]``."""
    n = acts.shape[1]
    params = jax.tree.map(lambda x: jnp.full((n,), x), env.default_params)
    keys = jax.random.split(jax.random.key(14), n)
    step = jax.jit(jax.vmap(env.step))
    outs = []
    for a in acts:
        outs.append(step(keys, state, a, params))
        state = outs[-1][1]
    return outs


def _assert_identical(want, got):
    for w, g in zip(jax.tree.leaves(want), jax.tree.leaves(got), strict=True):
        assert np.array_equal(w, g, equal_nan=True)


def test_threaded_c_engine_equals_the_loop(c_env, actions):
    """Six environments on 2 threads == the same stepped one after the other.

    Exactly, every leaf of every step: each state runs the same MuJoCo
    computation. One environment blows up (NaN from then on, in both).
    """
    threaded = HalfCheetah(backend="c", c_threads=2)
    assert threaded.c_engine.threads == 2 and c_env.c_engine.threads == 1
    n, t = 6, 4
    params = jax.tree.map(lambda x: jnp.full((n,), x), c_env.default_params)
    keys = jax.random.split(jax.random.key(13), n)
    _, start = jax.jit(jax.vmap(c_env.reset))(keys, params)
    # Environment 4 blows up on its first step (as in test_diverged_flag).
    start = start.replace(qvel=start.qvel.at[4, 3].set(1e6))
    acts = jnp.stack([jnp.roll(actions[:t], i, axis=-1) for i in range(n)], axis=1)
    got = _run_batch(threaded, start, acts)
    _assert_identical(_run_batch(c_env, start, acts), got)
    diverged = np.stack([out[5]["diverged"] for out in got])
    assert diverged[:, 4].all() and not np.delete(diverged, 4, axis=1).any()
    # A smaller batch afterwards runs on the first rows of the pool.
    small = jax.tree.map(lambda x: x[:3], start)
    _assert_identical(
        _run_batch(c_env, small, acts[:, :3]),
        _run_batch(threaded, small, acts[:, :3]),
    )


@pytest.mark.parametrize("threads", [0, -2, True, 2.0, "4"])
def test_c_engine_threads_must_be_a_positive_int(threads):
    with pytest.raises(ValueError, match="threads must be a positive int"):
        cheetah_c_module.CEngine(cheetah_model_module.load_model(), 2, threads=threads)
