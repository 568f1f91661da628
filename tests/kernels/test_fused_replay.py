"""The Pallas replays (interpret mode) against the XLA replay loop.

Both drop-ins, the fused kernel (``fused_replay_loop``, one launch) and the
chunked kernels (``chunked_replay_loop``, four launches per replay step; the
hidden layers of 6 and 7 units in chunks of 4, so every forward, gradient
and fixed-point sum spans two programs and a padded unit), pass the same
tests.

The reference is the learner's replay loop: a ``lax.scan`` of
``acerjax.acer.make_replay_step`` over the
drawn replay steps, replay step j active iff j < ν, vmapped over learners.
Both paths get the same agents, databases and random bits; the kernel draws
(i, K) from the bits outside, with the reference's functions.

Tolerance: float32 round-off, |kernel − reference| ≤ 5e-6 (1 + |reference|)
on every float leaf. The kernel sums in another order (blocked prefix sums,
padded tiles, per-tile reductions), so a replay step differs from the
reference by a few ulps, growing through the fixed-point method's divisions
over a run: after 6 steps the largest difference seen on the CPU was
1e-6 (1 + |reference|). Integer leaves (counters) must be equal.
"""

import functools
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from acerjax.acer import (
    AcerHParams,
    ReplayStepSpec,
    agent_init,
    all_finite,
    canonicalize_hparams,
    make_acer_networks,
    make_policy,
    make_replay_step,
    replay_bits,
    truncation_from_bits,
)
from acerjax.acer.step_rules import FixedPointRule
from acerjax.envs.base import BoxActions, DiscreteActions
from acerjax.kernels.replay_chunked import (
    chunked_replay_loop,
    chunked_replay_one,
    make_chunked_spec,
)
from acerjax.kernels.replay_layout import (
    fused_replay_loop,
    fused_replay_one,
    make_spec,
)

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "acer"))
from acer_toy_setup import random_buffer  # noqa: E402

OBS, CAPACITY, K_MAX, STEPS = 3, 16, 5, 6
ATOL, RTOL = 5e-6, 5e-6


def _problem(discrete: bool, flat: bool):
    space = DiscreteActions(3) if discrete else BoxActions(2, -1.0, 1.0)
    policy = make_policy(space)
    nets = make_acer_networks(
        OBS,
        policy.output_size,
        actor_hidden=6,
        critic_hidden=7,
    )
    return policy, nets


def _hparams(discrete: bool):
    """Three learners: fixed point, constant, fixed point with long windows.

    Each learner's networks have their own fixed-point options (codes, as
    a study's arms have): learner 0 the defaults, learner 2 an actor with
    ``scaling="decay"``, ``increment="exp"`` and a critic with
    ``scaling="current"``, ``hbar_floor="scaled"``.
    """
    base = jax.tree.map(lambda x: jnp.full(3, x, jnp.float32), AcerHParams().coded())
    return canonicalize_hparams(
        base.replace(
            gamma=jnp.array([0.9, 0.95, 0.99]),
            alpha=jnp.array([0.8, 0.9, 0.97]),
            rho=jnp.array([0.5, 0.6, 0.2]),
            b=jnp.array([2.0, 1.5, 3.0]),
            use_fixed_point=jnp.array([True, False, True]),
            actor_step_size=jnp.array([1e-2, 3e-2, 1e-2]),
            critic_step_size=jnp.array([2e-2, 5e-2, 1e-2]),
            actor_fixed_point=base.actor_fixed_point.replace(
                initial_step_size=jnp.array([0.1, 0.1, 0.05]),
                scaling=jnp.array([0.0, 0.0, 1.0]),
                increment=jnp.array([0.0, 1.0, 1.0]),
            ),
            critic_fixed_point=base.critic_fixed_point.replace(
                initial_step_size=jnp.array([0.1, 0.1, 0.05]),
                scaling=jnp.array([0.0, 2.0, 2.0]),
                hbar_floor=jnp.array([0.0, 1.0, 1.0]),
            ),
            temperature=jnp.full(3, 2.0),
            sigma=jnp.full(3, 0.7),
            # A tight bound so the penalty's gradient is exercised.
            penalty_coef=jnp.full(3, 0.5),
            penalty_bound=jnp.full(3, 0.3 if discrete else 0.2),
        )
    )


def _buffers(discrete: bool):
    # Wrapped around, exactly full, and a few tuples (windows hit the newest).
    bufs = [
        random_buffer(discrete, OBS, CAPACITY, n, s)[0]
        for n, s in ((23, 0), (16, 1), (4, 2))
    ]
    return jax.tree.map(lambda *x: jnp.stack(x), *bufs)


def _agents(nets, hp):
    """Random θ, ν with non-zero output layers; fixed-point states at them."""

    def one(key, h):
        agent = agent_init(nets, key, h)
        k_a, k_c = jax.random.split(jax.random.fold_in(key, 1))
        actor = jax.tree.map(
            lambda x: x + 0.5 * jax.random.normal(k_a, x.shape), agent.actor_params
        )
        critic = jax.tree.map(
            lambda x: x + 0.5 * jax.random.normal(k_c, x.shape), agent.critic_params
        )
        actor_tx, critic_tx = FixedPointRule().transforms(h)
        return agent.replace(
            actor_params=actor,
            critic_params=critic,
            actor_opt=actor_tx.init(actor),
            critic_opt=critic_tx.init(critic),
        )

    keys = jax.random.split(jax.random.key(3), 3)
    return jax.vmap(one)(keys, hp)


@functools.cache
def _reference(discrete: bool, flat: bool):
    policy, nets = _problem(discrete, flat)
    step = make_replay_step(
        ReplayStepSpec(
            networks=nets,
            policy=policy,
            k_max=K_MAX,
            step_rule=FixedPointRule(),
        )
    )

    def loop(agent, buffer, bits, num_replays, hp):
        def body(agent, xs):
            j, b = xs
            agent, _ = step(agent, buffer, b, j < num_replays, hp)
            return agent, None

        agent, _ = jax.lax.scan(body, agent, (jnp.arange(bits.shape[0]), bits))
        return agent

    return jax.jit(jax.vmap(loop))


def _spec(kernel: str, discrete: bool):
    """``(spec, nets, loop, one)`` of a drop-in for the test problem."""
    policy, nets = _problem(discrete, True)
    # Softmax: windows span up to three blocks of 2 rows; Gaussian: one
    # block of 8 holds the whole window (K_MAX + 1 = 6 rows).
    sizes = dict(
        k_max=K_MAX,
        capacity=CAPACITY,
        num_steps=STEPS,
        block_rows=2 if discrete else 8,
    )
    if kernel == "fused":
        spec = make_spec(nets, policy, **sizes)
        return spec, nets, fused_replay_loop, fused_replay_one
    spec = make_chunked_spec(nets, policy, chunk=4, **sizes)
    return spec, nets, chunked_replay_loop, chunked_replay_one


@functools.cache
def _kernel(kernel: str, discrete: bool):
    spec, nets, loop, _ = _spec(kernel, discrete)

    def run(agents, buffers, bits, num_replays, hp):
        return loop(spec, nets, agents, buffers, bits, num_replays, hp, interpret=True)

    return jax.jit(run)


KERNELS = ("fused", "chunked")


def _inputs(discrete: bool, flat: bool, seed: int = 0):
    _, nets = _problem(discrete, flat)
    hp = _hparams(discrete)
    agents = _agents(nets, hp)
    buffers = _buffers(discrete)
    keys = jax.random.split(jax.random.key(seed), 3)
    bits = jax.vmap(lambda k: replay_bits(k, STEPS))(keys)
    return agents, buffers, bits, hp


def _assert_close(actual, expected):
    assert jax.tree.structure(actual) == jax.tree.structure(expected)
    for a, e in zip(jax.tree.leaves(actual), jax.tree.leaves(expected), strict=True):
        assert a.dtype == e.dtype and a.shape == e.shape
        if jnp.issubdtype(e.dtype, jnp.integer):
            np.testing.assert_array_equal(a, e)
        else:
            np.testing.assert_allclose(a, e, rtol=RTOL, atol=ATOL)


@pytest.mark.parametrize("kernel", KERNELS)
@pytest.mark.parametrize("discrete", [True, False])
def test_one_replay_step_equals_the_reference(kernel, discrete):
    agents, buffers, bits, hp = _inputs(discrete, True)
    num = jnp.array([1, 1, 1], jnp.int32)
    expected = _reference(discrete, True)(agents, buffers, bits, num, hp)
    actual, ok = _kernel(kernel, discrete)(agents, buffers, bits, num, hp)
    _assert_close(actual, expected)
    assert ok.tolist() == [True, True, True]
    # The step moved every learner's actor and critic (not a comparison of
    # unchanged inputs).
    for new, old in (
        (expected.actor_params, agents.actor_params),
        (expected.critic_params, agents.critic_params),
    ):
        assert bool(jnp.all(jnp.any(new != old, axis=1)))


@pytest.mark.parametrize("kernel", KERNELS)
@pytest.mark.parametrize("discrete", [True, False])
def test_replay_loop_equals_the_reference(kernel, discrete):
    """ν replay steps per learner (ν differs by learner) in one launch."""
    agents, buffers, bits, hp = _inputs(discrete, True, seed=1)
    num = jnp.array([STEPS, 3, 0], jnp.int32)
    # The draws reach the K_max cap (learner 1's 4th step); learner 2's
    # database of 4 tuples ends every window at its newest tuple.
    ks = jax.vmap(jax.vmap(truncation_from_bits, (0, None, None)), (0, 0, None))(
        bits[..., 1], hp.rho, K_MAX
    )
    assert int(ks[1, 3]) == K_MAX
    expected = _reference(discrete, True)(agents, buffers, bits, num, hp)
    actual, ok = _kernel(kernel, discrete)(agents, buffers, bits, num, hp)
    _assert_close(actual, expected)
    assert ok.tolist() == [True, True, True]
    # Learner 2 ran no replay step: bit-identical.
    for a, e in zip(jax.tree.leaves(actual), jax.tree.leaves(agents), strict=True):
        np.testing.assert_array_equal(a[2], e[2])
    # Fixed-point learner 0's state moved (samples counted, a period ended
    # or β halved): the fixed-point arithmetic was exercised.
    opt = expected.actor_opt
    assert int(opt.count[0] + opt.num_periods[0] + opt.num_halvings[0]) > 0


@pytest.mark.parametrize("kernel", KERNELS)
def test_non_finite_learner_is_flagged_alone(kernel):
    agents, buffers, bits, hp = _inputs(True, True, seed=3)
    poisoned = agents.critic_params.at[1, 0].set(jnp.nan)
    agents = agents.replace(critic_params=poisoned)
    num = jnp.array([2, 2, 2], jnp.int32)
    expected = _reference(True, True)(agents, buffers, bits, num, hp)
    actual, ok = _kernel(kernel, True)(agents, buffers, bits, num, hp)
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


@pytest.mark.parametrize("kernel", KERNELS)
def test_unbatched_drop_in_under_vmap_is_the_batched_call(kernel):
    """The per-learner form (as the learner's vmapped replay loop calls it)."""
    spec, nets, _, one_learner = _spec(kernel, True)

    def one(agent, buffer, bits, num_replays, hp):
        return one_learner(
            spec, nets, agent, buffer, bits, num_replays, hp, interpret=True
        )

    agents, buffers, bits, hp = _inputs(True, True, seed=1)
    num = jnp.array([STEPS, 3, 0], jnp.int32)
    got, ok = jax.jit(jax.vmap(one))(agents, buffers, bits, num, hp)
    expected, expected_ok = _kernel(kernel, True)(agents, buffers, bits, num, hp)
    assert ok.tolist() == expected_ok.tolist()
    for a, e in zip(jax.tree.leaves(got), jax.tree.leaves(expected), strict=True):
        np.testing.assert_array_equal(a, e)
