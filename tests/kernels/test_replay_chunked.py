"""The chunked replay kernels (interpret mode) against the XLA replay loop.

The same problems, reference and tolerance as ``test_fused_replay.py``
(three learners with their own hyperparameters and fixed-point option
codes, databases wrapped, full and nearly empty): float leaves within
5e-6 (1 + |reference|), integer leaves equal. The networks' hidden layers
(6 and 7 units) come in chunks of 4, so every forward, gradient and
fixed-point sum spans two programs and a padded unit.
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from test_fused_replay import (
    CAPACITY,
    K_MAX,
    STEPS,
    _assert_close,
    _inputs,
    _problem,
    _reference,
)

from acerjax.acer import all_finite, truncation_from_bits
from acerjax.acer.step_rules import FixedPointRule
from acerjax.kernels.replay_chunked import (
    chunked_replay_loop,
    chunked_replay_one,
    make_chunked_spec,
)


def _spec(discrete: bool):
    policy, nets = _problem(discrete, True)
    # Softmax: windows span up to three blocks of 2 rows; Gaussian: one
    # block of 8 holds the whole window (K_MAX + 1 = 6 rows).
    spec = make_chunked_spec(
        nets,
        policy,
        k_max=K_MAX,
        capacity=CAPACITY,
        num_steps=STEPS,
        block_rows=2 if discrete else 8,
        chunk=4,
    )
    return spec, nets


@functools.cache
def _chunked(discrete: bool):
    spec, nets = _spec(discrete)

    def run(agents, buffers, bits, num_replays, hp):
        return chunked_replay_loop(
            spec, nets, agents, buffers, bits, num_replays, hp, interpret=True
        )

    return jax.jit(run)


def _max_scaled_diff(actual, expected) -> float:
    worst = 0.0
    for a, e in zip(jax.tree.leaves(actual), jax.tree.leaves(expected), strict=True):
        if jnp.issubdtype(e.dtype, jnp.floating):
            diff = jnp.where(a == e, 0.0, jnp.abs(a - e) / (1.0 + jnp.abs(e)))
            worst = max(worst, float(jnp.max(diff)))
    return worst


@pytest.mark.parametrize("discrete", [True, False])
def test_one_replay_step_equals_the_reference(discrete):
    agents, buffers, bits, hp = _inputs(discrete, True)
    num = jnp.array([1, 1, 1], jnp.int32)
    expected = _reference(discrete, True)(agents, buffers, bits, num, hp)
    actual, ok = _chunked(discrete)(agents, buffers, bits, num, hp)
    print(f"one step, discrete={discrete}: {_max_scaled_diff(actual, expected):.2e}")
    _assert_close(actual, expected)
    assert ok.tolist() == [True, True, True]
    for new, old in (
        (expected.actor_params, agents.actor_params),
        (expected.critic_params, agents.critic_params),
    ):
        assert bool(jnp.all(jnp.any(new != old, axis=1)))


@pytest.mark.parametrize("discrete", [True, False])
def test_replay_loop_equals_the_reference(discrete):
    """ν replay steps per learner (ν differs by learner), K reaching K_max."""
    agents, buffers, bits, hp = _inputs(discrete, True, seed=1)
    num = jnp.array([STEPS, 3, 0], jnp.int32)
    ks = jax.vmap(jax.vmap(truncation_from_bits, (0, None, None)), (0, 0, None))(
        bits[..., 1], hp.rho, K_MAX
    )
    assert int(ks[1, 3]) == K_MAX
    expected = _reference(discrete, True)(agents, buffers, bits, num, hp)
    actual, ok = _chunked(discrete)(agents, buffers, bits, num, hp)
    diff = _max_scaled_diff(actual, expected)
    print(f"{STEPS} steps, discrete={discrete}: {diff:.2e}")
    _assert_close(actual, expected)
    assert ok.tolist() == [True, True, True]
    # Learner 2 ran no replay step: bit-identical.
    for a, e in zip(jax.tree.leaves(actual), jax.tree.leaves(agents), strict=True):
        np.testing.assert_array_equal(a[2], e[2])
    opt = expected.actor_opt
    assert int(opt.count[0] + opt.num_periods[0] + opt.num_halvings[0]) > 0


def test_non_finite_learner_is_flagged_alone():
    agents, buffers, bits, hp = _inputs(True, True, seed=3)
    poisoned = agents.critic_params.at[1, 0].set(jnp.nan)
    agents = agents.replace(critic_params=poisoned)
    num = jnp.array([2, 2, 2], jnp.int32)
    expected = _reference(True, True)(agents, buffers, bits, num, hp)
    actual, ok = _chunked(True)(agents, buffers, bits, num, hp)
    reference_ok = jax.vmap(
        lambda a: (
            all_finite((a.actor_params, a.critic_params))
            & FixedPointRule().state_ok(a.actor_opt)
            & FixedPointRule().state_ok(a.critic_opt)
        )
    )(expected)
    assert reference_ok.tolist() == [True, False, True]
    assert ok.tolist() == reference_ok.tolist()
    healthy = jnp.array([0, 2])
    _assert_close(
        jax.tree.map(lambda x: x[healthy], actual),
        jax.tree.map(lambda x: x[healthy], expected),
    )


def test_unbatched_drop_in_under_vmap_is_the_batched_call():
    """The per-learner form (as the learner's vmapped replay loop calls it)."""
    spec, nets = _spec(True)

    def one(agent, buffer, bits, num_replays, hp):
        return chunked_replay_one(
            spec, nets, agent, buffer, bits, num_replays, hp, interpret=True
        )

    agents, buffers, bits, hp = _inputs(True, True, seed=1)
    num = jnp.array([STEPS, 3, 0], jnp.int32)
    got, ok = jax.jit(jax.vmap(one))(agents, buffers, bits, num, hp)
    expected, expected_ok = _chunked(True)(agents, buffers, bits, num, hp)
    assert ok.tolist() == expected_ok.tolist()
    for a, e in zip(jax.tree.leaves(got), jax.tree.leaves(expected), strict=True):
        np.testing.assert_array_equal(a, e)
