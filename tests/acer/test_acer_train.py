"""The learner program: determinism, vmap == loop, seeds, keys, metrics, faults."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from acer_toy_setup import CHUNK, toy_config
from toy_envs import PointMass

from acerjax.acer import LinearRamp, hparam_grid, make_learner, make_train


def _leaves_equal(a, b):
    la, lb = jax.tree.leaves(a), jax.tree.leaves(b)
    assert len(la) == len(lb)
    for x, y in zip(la, lb, strict=True):
        if jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key):
            x, y = jax.random.key_data(x), jax.random.key_data(y)
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def _learner(tree, i):
    return jax.tree.map(lambda x: x[i], tree)


def test_same_seed_is_bit_identical(discrete_setup, discrete_clean_run):
    s = discrete_setup
    state1, metrics1 = s.run(s.init(), s.hparams)
    _leaves_equal(state1, discrete_clean_run["state1"])
    _leaves_equal(metrics1, discrete_clean_run["metrics1"])


def test_different_seeds_differ(discrete_setup, discrete_clean_run):
    # Learners 0 and 1 share the fixed-point setting; 2 and 3 the constant one.
    state0 = discrete_clean_run["state0"]
    metrics = discrete_clean_run["metrics2"]
    actor_tree = jax.vmap(discrete_setup.learner.networks.actor_tree)
    for a, b in ((0, 1), (2, 3)):
        ka = actor_tree(state0.agent.actor_params)["params"]["hidden"]["kernel"]
        assert not np.allclose(ka[a], ka[b])
        n = int(min(metrics["episode/count"][a], metrics["episode/count"][b]))
        assert n > 5
        ra, rb = metrics["episode/return"][a, :n], metrics["episode/return"][b, :n]
        assert not np.allclose(ra, rb)


def test_vmapped_batch_equals_per_learner_loop(discrete_setup, discrete_clean_run):
    s = discrete_setup
    run_one = jax.jit(functools.partial(s.learner.run, num_steps=CHUNK))
    batched = discrete_clean_run["state1"]
    for i in range(len(s.names)):
        state = s.learner.init(s.keys[i], _learner(s.hparams, i))
        _leaves_equal(state, _learner(discrete_clean_run["state0"], i))
        state, _ = run_one(state, _learner(s.hparams, i))
        got = _learner(batched, i)
        # Same program per learner, but vmap changes XLA's kernels (batched
        # matmuls): compare to float32 rounding, and require identical
        # discrete history (every episode the same length).
        np.testing.assert_array_equal(state.table.length, got.table.length)
        for x, y in zip(
            jax.tree.leaves(state.agent), jax.tree.leaves(got.agent), strict=True
        ):
            np.testing.assert_allclose(
                np.asarray(x), np.asarray(y), rtol=1e-4, atol=1e-5
            )


def test_episode_table_is_consistent(discrete_setup, discrete_clean_run):
    s = discrete_setup
    state = discrete_clean_run["state2"]
    m = discrete_clean_run["metrics2"]
    hp = s.hparams
    max_steps = int(PointMass().default_params.max_steps)
    for i, name in enumerate(s.names):
        count = int(m["episode/count"][i])
        assert 5 < count < s.config.max_episodes
        lengths = np.asarray(m["episode/length"][i])
        # Every step belongs to a finished episode or to the running one.
        assert lengths[:count].sum() + int(state.episode.length[i]) == 2 * CHUNK
        assert int(m["train/env_steps"][i]) == 2 * CHUNK
        assert np.all(np.isnan(np.asarray(m["episode/return"][i, count:])))
        assert np.all(np.isfinite(np.asarray(m["episode/return"][i, :count])))
        # Toy env: success ⇔ terminated before the time limit.
        success = np.asarray(m["episode/success"][i, :count])
        assert np.all(success[lengths[:count] < max_steps])
        actor = np.asarray(m["episode/actor_step_size"][i, :count])
        critic = np.asarray(m["episode/critic_step_size"][i, :count])
        if name == "fixed_point":
            assert np.all((actor > 0) & (actor < 10)) and np.all(
                (critic > 0) & (critic < 10)
            )
        else:  # constant learners report the constant itself
            np.testing.assert_array_equal(actor, np.asarray(hp.actor_step_size)[i])
            np.testing.assert_array_equal(critic, np.asarray(hp.critic_step_size)[i])
        assert not bool(m["fault/flag"][i]) and int(m["fault/step"][i]) == -1


def test_fault_in_environment_is_isolated(discrete_setup, discrete_clean_run):
    s = discrete_setup
    clean = discrete_clean_run["state1"]
    env_params = jax.vmap(lambda _: PointMass().default_params)(
        jnp.arange(len(s.names))
    )
    bad = 2  # a constant learner whose observations turn NaN at episode step 30
    env_params = env_params.replace(nan_at_step=env_params.nan_at_step.at[bad].set(30))
    state1, metrics1 = s.run(s.init(env_params), s.hparams)
    assert bool(metrics1["fault/flag"][bad])
    # Episode step 30 is environment step ≥ 29 (the first step is 0).
    assert 29 <= int(metrics1["fault/step"][bad]) < CHUNK
    assert int(metrics1["train/env_steps"][bad]) == int(metrics1["fault/step"][bad])
    others = [i for i in range(len(s.names)) if i != bad]
    for i in others:  # bit-identical to the batch without the fault
        _leaves_equal(
            _learner(state1, i).replace(env_params=None),
            _learner(clean, i).replace(env_params=None),
        )
        assert not bool(metrics1["fault/flag"][i])
    # Frozen: another chunk leaves its carry unchanged.
    state2, _ = s.run(state1, s.hparams)
    _leaves_equal(_learner(state2, bad), _learner(state1, bad))


def test_fault_in_parameters_is_isolated(discrete_setup, discrete_clean_run):
    s = discrete_setup
    state1 = discrete_clean_run["state1"]
    bad = 1  # a fixed-point learner gets a NaN critic weight mid-run
    flat = state1.agent.critic_params  # [B, P]: one vector per learner
    assert flat.ndim == 2
    poisoned = state1.replace(
        agent=state1.agent.replace(critic_params=flat.at[bad, -1].set(jnp.nan))
    )
    state2, metrics2 = s.run(poisoned, s.hparams)
    assert bool(metrics2["fault/flag"][bad])
    assert int(metrics2["fault/step"][bad]) == CHUNK
    for i in range(len(s.names)):
        if i == bad:  # frozen at the poisoned carry
            _leaves_equal(
                _learner(state2, i).replace(fault=None),
                _learner(poisoned, i).replace(fault=None),
            )
        else:
            _leaves_equal(
                _learner(state2, i), _learner(discrete_clean_run["state2"], i)
            )


@pytest.fixture(scope="module")
def tiny():
    """A tiny learner whose batched ``run`` takes one environment step per call."""
    # ν(t) = ⌊2 · min(t, 20) / 20⌋: 0 for t < 10, 1 for t < 20, then 2.
    config = toy_config(
        True,
        actor_hidden=4,
        critic_hidden=4,
        buffer_size=64,
        comp_steps=2,
        intensity=LinearRamp(min_capacity=20),
        max_episodes=8,
    )
    learner = make_learner(config)
    hp, _ = hparam_grid(config.hparams, [0.05])
    state0 = learner.jit_batched_init()(jax.random.split(jax.random.key(0), 2), hp)
    return learner, hp, state0, learner.jit_batched_run(1)


def test_replay_is_masked_until_the_ramp_starts(tiny):
    # Networks and FP states are untouched for the first 10 environment
    # steps (ν = 0), then they move.
    learner, hp, state0, run = tiny
    state = state0
    for _ in range(10):  # t = 0 … 9
        state, _ = run(state, hp)
    _leaves_equal(state.agent, state0.agent)
    assert int(state.buffer.size[0]) == 10
    state, _ = run(state, hp)  # t = 10: one replay step
    for i in range(2):
        changed = jax.tree.map(
            lambda a, b, i=i: bool(jnp.any(a[i] != b[i])),
            state.agent.actor_params,
            state0.agent.actor_params,
        )
        assert any(jax.tree.leaves(changed))


def test_geometric_mean_of_fixed_point_step_sizes(tiny):
    # Eq. (21): the table holds exp(mean ln β) over the episode's steps, β
    # read after each step's replays.
    learner, hp, state, run = tiny
    logs = {"actor": [], "critic": []}
    for _ in range(3 * 100):
        state, m = run(state, hp)
        logs["actor"].append(np.log(np.float64(m["train/actor_step_size"][0])))
        logs["critic"].append(np.log(np.float64(m["train/critic_step_size"][0])))
        if int(m["episode/count"][0]) >= 2:
            break
    lengths = np.asarray(m["episode/length"][0, :2])
    for name in ("actor", "critic"):
        first = np.exp(np.mean(logs[name][: lengths[0]]))
        second = np.exp(np.mean(logs[name][lengths[0] : lengths.sum()]))
        table = np.asarray(m[f"episode/{name}_step_size"][0, :2])
        np.testing.assert_allclose(table, [first, second], rtol=1e-5)
    assert len(set(logs["actor"])) > 1  # β did change along the way


def test_train_sweep_runs_under_key_reuse_checking():
    config = toy_config(
        True,
        actor_hidden=4,
        critic_hidden=4,
        buffer_size=32,
        comp_steps=2,
        intensity=LinearRamp(min_capacity=10),
        max_episodes=4,
        num_env_steps=20,
    )
    train = make_train(config)
    hp, names = hparam_grid(config.hparams, [0.01])
    keys = jax.random.split(jax.random.key(1), len(names))
    with jax.debug_key_reuse(True):
        state, metrics = jax.jit(jax.vmap(train))(keys, hp)
    assert np.all(np.asarray(metrics["train/env_steps"]) == 20)
    assert not np.any(np.asarray(metrics["fault/flag"]))
