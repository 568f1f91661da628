"""Policies and networks: log-probability gradients against finite differences.

Gradients are checked in float64 inside ``jax.enable_x64(True)`` (scoped: the
session stays float32) by central differences on the network parameters, and
against the closed forms ∇_μ ln softmax(μ/τ)_a = (e_a − p)/τ and
∇_μ ln N(a; μ, σ²I) = (a − μ)/σ².
"""

import jax
import jax.flatten_util
import jax.numpy as jnp
import numpy as np
import pytest

from acerjax.acer import (
    AcerHParams,
    GaussianPolicy,
    SoftmaxPolicy,
    make_acer_networks,
    make_mlp,
    make_policy,
)
from acerjax.acer.policies import bound_penalty
from acerjax.envs.base import BoxActions, DiscreteActions


def _random_params(net, key, obs_size):
    """Network params with non-zero output weights (init has zero ones)."""
    params = net.init(key, jnp.zeros(obs_size))
    leaves, tree = jax.tree.flatten(params)
    keys = jax.random.split(jax.random.key(99), len(leaves))
    leaves = [
        x + 0.5 * jax.random.normal(k, x.shape)
        for x, k in zip(leaves, keys, strict=True)
    ]
    return jax.tree.unflatten(tree, leaves)


def _fd_check(fn, params, n_coords=12, eps=1e-6):
    """Compare jax.grad(fn) with central differences on random coordinates."""
    flat, unravel = jax.flatten_util.ravel_pytree(params)
    gflat, _ = jax.flatten_util.ravel_pytree(jax.jit(jax.grad(fn))(params))
    coords = np.random.default_rng(0).choice(
        flat.shape[0], size=n_coords, replace=False
    )
    steps = eps * jnp.eye(flat.shape[0], dtype=flat.dtype)[coords]  # [n, P]
    f = jax.jit(jax.vmap(lambda x: fn(unravel(x))))
    fd = (f(flat + steps) - f(flat - steps)) / (2 * eps)
    np.testing.assert_allclose(
        np.asarray(gflat)[coords], np.asarray(fd), rtol=1e-6, atol=1e-9
    )


@pytest.mark.parametrize("activation", ["tanh", "logistic"])
def test_softmax_log_prob_gradient_finite_differences(activation):
    with jax.enable_x64(True):
        policy = SoftmaxPolicy(4)
        net = make_mlp(5, 4, activation)
        params = jax.tree.map(
            lambda x: x.astype(jnp.float64), _random_params(net, jax.random.key(0), 3)
        )
        obs = jnp.array([0.3, -1.2, 0.7], jnp.float64)
        pp = AcerHParams(temperature=2.0)
        fn = lambda p: policy.log_prob(net.apply(p, obs), 2, pp)  # noqa: E731
        assert fn(params).dtype == jnp.float64
        _fd_check(fn, params)


def test_gaussian_log_prob_gradient_finite_differences():
    with jax.enable_x64(True):
        policy = GaussianPolicy(dim=2, low=-1.0, high=1.0)
        net = make_mlp(6, 2)
        params = jax.tree.map(
            lambda x: x.astype(jnp.float64), _random_params(net, jax.random.key(1), 3)
        )
        obs = jnp.array([0.5, 0.1, -0.4], jnp.float64)
        action = jnp.array([0.2, -0.9], jnp.float64)
        pp = AcerHParams(sigma=0.4)
        fn = lambda p: policy.log_prob(net.apply(p, obs), action, pp)  # noqa: E731
        _fd_check(fn, params)


def test_penalty_gradient_finite_differences():
    with jax.enable_x64(True):
        policy = SoftmaxPolicy(3)
        net = make_mlp(4, 3)
        params = jax.tree.map(
            lambda x: 30.0 * x.astype(jnp.float64),  # outputs well past ±20
            _random_params(net, jax.random.key(2), 2),
        )
        obs = jnp.array([1.0, -1.0], jnp.float64)
        pp = AcerHParams(penalty_coef=1.0, penalty_bound=20.0)
        fn = lambda p: policy.penalty(net.apply(p, obs), pp)  # noqa: E731
        assert float(fn(params)) > 0.0
        _fd_check(fn, params)


def test_closed_form_mean_gradients():
    mu = jnp.array([1.0, -2.0, 0.5])
    tau = 10.0
    g = jax.grad(
        lambda m: SoftmaxPolicy(3).log_prob(m, 0, AcerHParams(temperature=tau))
    )(mu)
    p = np.exp(np.asarray(mu) / tau)
    p /= p.sum()
    np.testing.assert_allclose(g, (np.eye(3)[0] - p) / tau, rtol=1e-6)

    a = jnp.array([0.3, 0.1, -0.2])
    sigma = 0.25
    g = jax.grad(
        lambda m: GaussianPolicy(3, -1.0, 1.0).log_prob(m, a, AcerHParams(sigma=sigma))
    )(mu)
    np.testing.assert_allclose(
        g, (np.asarray(a) - np.asarray(mu)) / sigma**2, rtol=1e-6
    )


def test_log_probs_normalise():
    # Softmax: Σ_a π(a) = 1. Gaussian: ln N at the mean = −A (ln σ + ½ ln 2π).
    pp = AcerHParams(temperature=3.0, sigma=0.5)
    mu = jnp.array([4.0, -1.0, 2.0])
    total = sum(float(jnp.exp(SoftmaxPolicy(3).log_prob(mu, a, pp))) for a in range(3))
    assert total == pytest.approx(1.0, abs=1e-6)
    lp = GaussianPolicy(3, -1.0, 1.0).log_prob(mu, mu, pp)
    assert float(lp) == pytest.approx(
        -3 * (np.log(0.5) + 0.5 * np.log(2 * np.pi)), rel=1e-6
    )


def test_sampling_matches_the_distribution():
    pp = AcerHParams(temperature=1.0, sigma=0.3)
    keys = jax.random.split(jax.random.key(3), 20_000)
    mu = jnp.array([0.0, 1.0, 2.0])
    a, lp = jax.vmap(lambda k: SoftmaxPolicy(3).sample(k, mu, pp))(keys)
    p = np.exp(np.asarray(mu))
    p /= p.sum()
    np.testing.assert_allclose(
        np.bincount(np.asarray(a), minlength=3) / 20_000, p, atol=0.015
    )
    np.testing.assert_allclose(np.exp(lp), p[np.asarray(a)], rtol=1e-5)
    g = GaussianPolicy(3, -1.0, 1.0)
    a, _ = jax.vmap(lambda k: g.sample(k, mu, pp))(keys)
    np.testing.assert_allclose(np.asarray(a).mean(0), mu, atol=0.015)
    np.testing.assert_allclose(np.asarray(a).std(0), 0.3, rtol=0.03)
    assert float(jnp.max(g.env_action(a))) <= 1.0


def test_bound_penalty_value():
    # Hand-computed: (21 − 20)² + (23 − 20)² = 1 + 9 = 10; c = 0.5 halves it.
    assert float(bound_penalty(jnp.array([21.0, -23.0, 5.0]), 0.5, 20.0)) == 5.0


def test_make_policy_picks_the_paper_actor():
    assert make_policy(DiscreteActions(6)) == SoftmaxPolicy(6)
    assert make_policy(BoxActions(6, -1.0, 1.0)) == GaussianPolicy(6, -1.0, 1.0)


def test_network_initialisation():
    # Hidden weights and biases N(0, 1), output layer zero (Section 6.1.2).
    nets = make_acer_networks(40, 3, actor_hidden=200, critic_hidden=150)
    actor, critic = nets.init(jax.random.key(0))  # flat vectors [P]
    assert actor.ndim == critic.ndim == 1
    trees = ((nets.actor_tree(actor), 200), (nets.critic_tree(critic), 150))
    for params, hidden in trees:
        w = np.asarray(params["params"]["hidden"]["kernel"])
        assert w.shape == (40, hidden)
        assert abs(w.mean()) < 0.02 and abs(w.std() - 1.0) < 0.02
        assert np.asarray(params["params"]["hidden"]["bias"]).std() > 0.8
        assert np.all(np.asarray(params["params"]["output"]["kernel"]) == 0)
        assert np.all(np.asarray(params["params"]["output"]["bias"]) == 0)
    assert type(nets.actor) is type(nets.critic)  # one factory
    obs = jnp.ones((5, 40))
    assert nets.actor_apply(actor, obs).shape == (5, 3)
    assert nets.critic_apply(critic, obs).shape == (5,)
    a2, _ = nets.init(jax.random.key(1))
    assert not np.allclose(a2, actor)


def test_logistic_activation_option():
    net = make_mlp(3, 1, "logistic")
    params = _random_params(net, jax.random.key(0), 2)
    x = jnp.array([0.2, -0.1])
    h = jax.nn.sigmoid(
        x @ params["params"]["hidden"]["kernel"] + params["params"]["hidden"]["bias"]
    )
    want = h @ params["params"]["output"]["kernel"] + params["params"]["output"]["bias"]
    np.testing.assert_allclose(net.apply(params, x), want, rtol=1e-6)
    with pytest.raises(ValueError, match="activation"):
        make_mlp(3, 1, "relu")


def test_softmax_log_prob_is_the_chosen_log_softmax_without_a_scatter():
    # The one-hot select gives take_along_axis's values bit for bit, and its
    # gradient is elementwise: no scatter kernel in the compiled backward.
    policy, pp = SoftmaxPolicy(6), AcerHParams()
    mu = jax.random.normal(jax.random.key(0), (4, 42, 6)) * 30.0
    actions = jax.random.randint(jax.random.key(1), (4, 42), 0, 6)
    logp_all = jax.nn.log_softmax(mu / pp.temperature, axis=-1)
    expected = jnp.take_along_axis(logp_all, actions[..., None], axis=-1)[..., 0]
    got = policy.log_prob(mu, actions, pp)
    assert jnp.array_equal(got, expected)
    assert jnp.array_equal(policy.log_prob(mu, actions.astype(jnp.float32), pp), got)

    grad = jax.jit(jax.grad(lambda m: policy.log_prob(m, actions, pp).sum()))
    assert " scatter(" not in grad.lower(mu).compile().as_text()
    one_hot = jax.nn.one_hot(actions, 6)
    expected_grad = (one_hot - jax.nn.softmax(mu / pp.temperature)) / pp.temperature
    assert jnp.allclose(grad(mu), expected_grad, atol=1e-6)
