"""One replay step against a direct re-implementation of Algorithms 2 and 4.

The reference rebuilds the window from the Python list of inserted tuples,
computes z with the NumPy loop of ``acer_reference`` and the gradients with
one plain ``jax.grad`` per point:

    actor  g(p) = ∇_p [−z(p, ν) ln π(aᵢ; sᵢ, p) + l(sᵢ, p)],  p ∈ {θ, θ*}
    critic g(q) = ∇_q [−z(θ', q) V̄(sᵢ; q)],                  q ∈ {ν, ν*}

then applies θ − βg (constant) or the ``acerjax.optim.fixed_point`` module.
"""

import functools
import types

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from acer_reference import coefficient_loop
from acer_toy_setup import random_buffer

from acerjax.acer import (
    AcerHParams,
    ReplayStepSpec,
    agent_init,
    canonicalize_hparams,
    make_acer_networks,
    make_policy,
    make_replay_step,
    replay_bits,
)
from acerjax.envs.base import BoxActions, DiscreteActions
from acerjax.optim import FixedPointHyperParams, fixed_point_step

OBS, CAPACITY, K_MAX = 3, 16, 5
W = K_MAX + 1

# Window rows per block of the replay step's loop: one row at a time, blocks
# that end past the window (4 does not divide W = 6), the whole window in one
# block, and the default. The reference's numbers must not depend on it.
BLOCKS = [1, 4, 8]


def _problem(discrete, window_block=8):
    space = DiscreteActions(3) if discrete else BoxActions(2, -1.0, 1.0)
    policy = make_policy(space)
    nets = make_acer_networks(OBS, policy.output_size, actor_hidden=6, critic_hidden=7)
    spec = ReplayStepSpec(
        networks=nets, policy=policy, k_max=K_MAX, window_block=window_block
    )
    return policy, nets, spec


def _fill(policy, discrete, count=23, seed=0):
    """A wrapped-around database of random tuples; returns (buffer, tuples)."""
    return random_buffer(discrete, OBS, CAPACITY, count, seed)


def _perturbed(tree, key, scale=0.5):
    leaves, treedef = jax.tree.flatten(tree)
    keys = jax.random.split(key, len(leaves))
    out = [
        x + scale * jax.random.normal(k, x.shape)
        for x, k in zip(leaves, keys, strict=True)
    ]
    return jax.tree.unflatten(treedef, out)


def _agent(nets, hp, key):
    agent = agent_init(nets, key, hp)
    # Non-zero output layers, so every term of the gradients is exercised.
    return agent.replace(
        actor_params=_perturbed(agent.actor_params, jax.random.key(11)),
        critic_params=_perturbed(agent.critic_params, jax.random.key(12)),
    )


@functools.cache
def _reference_fns(policy, nets):
    """Jitted pieces of the reference (plain forward passes and jax.grad)."""

    @jax.jit
    def forward(actor, critic, obs, next_obs, actions, pp):
        log_probs = policy.log_prob(nets.actor_apply(actor, obs), actions, pp)
        return (
            log_probs,
            nets.critic_apply(critic, obs),
            nets.critic_apply(critic, next_obs),
        )

    @jax.jit
    def actor_grad(p, zz, obs, action, pp):
        def loss(p):
            mu = nets.actor_apply(p, obs)
            return -zz * policy.log_prob(mu, action, pp) + policy.penalty(mu, pp)

        return jax.grad(loss)(p)

    @jax.jit
    def critic_grad(q, zz, obs):
        return jax.grad(lambda q: -zz * nets.critic_apply(q, obs))(q)

    return types.SimpleNamespace(
        forward=forward, actor_grad=actor_grad, critic_grad=critic_grad
    )


def _fixed_point(state, params, g, g_star, hp):
    """The fixed-point module's step, applied as an optax update (as the rule does)."""
    next_params, new_state = fixed_point_step(state, g, g_star, hp)
    return optax.apply_updates(params, next_params - params), new_state


def _reference_step(policy, nets, hp, agent, tuples, offset, K):
    pp = hp
    win = tuples[offset : offset + W]
    n = len(win)
    ended = [bool(t.terminated or t.truncated) for t in win]
    ended[-1] = ended[-1] or offset + n == len(tuples)  # newest stored tuple
    obs = jnp.stack([t.obs for t in win])
    next_obs = jnp.stack([t.next_obs for t in win])
    actions = jnp.stack([t.action for t in win])
    old_lp = np.array([float(t.log_prob) for t in win])
    rewards = [float(t.reward) for t in win]
    terminated = [bool(t.terminated) for t in win]
    g_, a_, b_ = float(hp.gamma), float(hp.alpha), float(hp.b)

    fns = _reference_fns(policy, nets)

    def z(actor, critic):
        log_probs, values, next_values = fns.forward(
            actor, critic, obs, next_obs, actions, pp
        )
        ratios = np.exp(np.asarray(log_probs) - old_lp)
        return coefficient_loop(
            rewards, values, next_values, ratios, terminated, ended, K, g_, a_, b_
        )

    def actor_grad(p, zz):
        return fns.actor_grad(p, zz, obs[0], actions[0], pp)

    def critic_grad(q, zz):
        return fns.critic_grad(q, zz, obs[0])

    theta, nu = agent.actor_params, agent.critic_params
    theta_star, nu_star = agent.actor_opt.anchor, agent.critic_opt.anchor
    g = actor_grad(theta, z(theta, nu))
    g_star = actor_grad(theta_star, z(theta_star, nu))
    if bool(hp.use_fixed_point):
        theta_new, actor_opt = _fixed_point(
            agent.actor_opt, theta, g, g_star, hp.actor_fixed_point
        )
    else:
        actor_opt = agent.actor_opt
        theta_new = jax.tree.map(lambda p, gg: p - hp.actor_step_size * gg, theta, g)
    g = critic_grad(nu, z(theta_new, nu))
    g_star = critic_grad(nu_star, z(theta_new, nu_star))
    if bool(hp.use_fixed_point):
        nu_new, critic_opt = _fixed_point(
            agent.critic_opt, nu, g, g_star, hp.critic_fixed_point
        )
    else:
        critic_opt = agent.critic_opt
        nu_new = jax.tree.map(lambda p, gg: p - hp.critic_step_size * gg, nu, g)
    return agent.replace(
        actor_params=theta_new,
        critic_params=nu_new,
        actor_opt=actor_opt,
        critic_opt=critic_opt,
    )


def _hp(use_fp):
    return canonicalize_hparams(
        AcerHParams(
            gamma=0.9,
            alpha=0.8,
            rho=0.7,
            b=1.5,
            temperature=2.0,
            sigma=0.7,
            penalty_bound=0.5,
            use_fixed_point=use_fp,
            actor_step_size=0.05,
            critic_step_size=0.03,
            actor_fixed_point=FixedPointHyperParams(alpha0=0.2, initial_step_size=0.02),
            critic_fixed_point=FixedPointHyperParams(
                alpha0=0.3, initial_step_size=0.02
            ),
        )
    )


@functools.cache
def _jitted_step(discrete, window_block=8):
    return jax.jit(make_replay_step(_problem(discrete, window_block)[2]))


def _assert_trees_close(a, b, rtol=2e-5, atol=1e-6):
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=rtol, atol=atol)


@pytest.mark.parametrize("block", BLOCKS)
@pytest.mark.parametrize("discrete", [True, False])
def test_constant_rule_matches_reference(discrete, block):
    policy, nets, _ = _problem(discrete, block)
    buf, tuples = _fill(policy, discrete)
    hp = _hp(False)
    agent = _agent(nets, hp, jax.random.key(0))
    step = _jitted_step(discrete, block)
    for i in range(4):
        new, info = step(
            agent, buf, replay_bits(jax.random.key(100 + i)), jnp.bool_(True), hp
        )
        want = _reference_step(
            policy, nets, hp, agent, tuples, int(info.offset), int(info.truncation)
        )
        _assert_trees_close(new, want)
        assert not np.allclose(
            nets.actor_tree(new.actor_params)["params"]["output"]["kernel"],
            nets.actor_tree(agent.actor_params)["params"]["output"]["kernel"],
        )
        agent = new


@pytest.mark.parametrize("block", BLOCKS)
def test_fixed_point_rule_matches_reference(block):
    policy, nets, _ = _problem(True, block)
    buf, tuples = _fill(policy, True, seed=1)
    hp = _hp(True)
    agent = _agent(nets, hp, jax.random.key(1))
    step = _jitted_step(True, block)
    for i in range(6):
        new, info = step(
            agent, buf, replay_bits(jax.random.key(200 + i)), jnp.bool_(True), hp
        )
        want = _reference_step(
            policy, nets, hp, agent, tuples, int(info.offset), int(info.truncation)
        )
        _assert_trees_close(new, want)
        agent = new
    # The anchors are distinct points by now (else g* = g proves nothing).
    diff = jax.tree.map(
        lambda a, b: float(jnp.max(jnp.abs(a - b))),
        agent.actor_params,
        agent.actor_opt.anchor,
    )
    assert max(jax.tree.leaves(diff)) > 0


@pytest.mark.parametrize("use_fp", [True, False])
def test_inactive_step_is_bit_identical(use_fp):
    policy, nets, _ = _problem(True)
    buf, _ = _fill(policy, True)
    hp = _hp(use_fp)
    agent = _agent(nets, hp, jax.random.key(2))
    step = _jitted_step(True)
    new, info = step(agent, buf, replay_bits(jax.random.key(3)), jnp.bool_(False), hp)
    assert not bool(info.active)
    for a, b in zip(jax.tree.leaves(agent), jax.tree.leaves(new), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_constant_learner_never_touches_its_fixed_point_state():
    policy, nets, _ = _problem(True)
    buf, _ = _fill(policy, True)
    hp = _hp(False)
    agent = _agent(nets, hp, jax.random.key(4))
    new, _ = _jitted_step(True)(
        agent, buf, replay_bits(jax.random.key(5)), jnp.bool_(True), hp
    )
    for a, b in zip(
        jax.tree.leaves(agent.actor_opt), jax.tree.leaves(new.actor_opt), strict=True
    ):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
