"""Learning behaviour of `fixed_point` on stochastic problems (10 seeds vmapped).

* A blind start (β₀ = 1) on a noisy ill-conditioned quadratic where every
  constant step ≥ 0.1 diverges (λ_max = 100, stability edge 2/λ_max = 0.02).
* Online two-layer sigmoid-MLP regression, one sample per step, against a
  factor-2 grid of constant SGD step-sizes fed the very same samples.
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from acerjax.optim import fixed_point

SEEDS = jnp.arange(10)

# -- Noisy ill-conditioned quadratic -------------------------------------------

_LAMBDA = jnp.logspace(0.0, 2.0, 10)  # curvatures 1 … 100


def _quad_loss(theta):
    return 0.5 * jnp.sum(_LAMBDA * theta**2)


def _quad_grad(theta, xi):
    return _LAMBDA * (theta - xi)  # g(θ, ξ) of ½Σλ(θ − ξ)², ξ ~ N(0, 0.3²)


def _quad_run(opt, seed, steps=3000, fp=True):
    key = jax.random.key(seed)
    theta = 3.0 * jnp.ones(10)
    state = opt.init(theta)

    def body(carry, k):
        theta, state = carry
        xi = 0.3 * jax.random.normal(k, (10,))
        extra = {"grads_at_anchor": _quad_grad(state.anchor, xi)} if fp else {}
        updates, state = opt.update(_quad_grad(theta, xi), state, theta, **extra)
        theta = optax.apply_updates(theta, updates)
        anchor_loss = _quad_loss(state.anchor) if fp else _quad_loss(theta)
        return (theta, state), (
            _quad_loss(theta),
            anchor_loss,
            state.step_size if fp else jnp.nan,
        )

    (theta, state), trace = jax.lax.scan(
        body, (theta, state), jax.random.split(key, steps)
    )
    return theta, trace


def test_blind_start_on_ill_conditioned_quadratic():
    # The problem is hard for constants: β = 0.1 (and anything above) diverges.
    # (Seeds are jit arguments, not constants XLA would constant-fold.)
    _, (sgd_loss, _, _) = jax.jit(
        jax.vmap(lambda s: _quad_run(optax.sgd(0.1), s, steps=300, fp=False))
    )(SEEDS)
    assert not np.all(np.isfinite(np.asarray(sgd_loss[:, -1])))

    theta, (loss, anchor_loss, beta) = jax.jit(
        jax.vmap(lambda s: _quad_run(fixed_point(), s))
    )(SEEDS)
    loss, anchor_loss, beta = map(np.asarray, (loss, anchor_loss, beta))
    initial = float(_quad_loss(3.0 * jnp.ones(10)))
    assert np.all(np.isfinite(loss)) and np.all(np.isfinite(beta))
    assert np.all(np.isfinite(np.asarray(theta)))
    # β was halved below the stability edge 2/λ_max and stayed there.
    assert np.all(beta[:, -1] < 2.0 / 100.0)
    assert np.all(beta[:, 500:] < 2.0 / 100.0)
    # The anchor never rose above the initial loss; the final loss fell by 100x.
    assert np.all(anchor_loss <= initial * (1 + 1e-6))
    assert np.all(loss[:, -200:].mean(1) < 1e-2 * initial)


# -- Online two-layer MLP regression -------------------------------------------

_D, _H, _TEACHER_H, _NOISE, _STEPS = 4, 20, 8, 0.5, 4000


def _mlp(p, x):
    return jax.nn.sigmoid(x @ p["w1"] + p["b1"]) @ p["w2"] + p["b2"]


def _teacher_and_test_set():
    k = jax.random.split(jax.random.key(1234), 4)
    teacher = {
        "w1": 2.0 * jax.random.normal(k[0], (_D, _TEACHER_H)),
        "b1": jax.random.normal(k[1], (_TEACHER_H,)),
        "w2": 2.0 * jax.random.normal(k[2], (_TEACHER_H,)),
        "b2": jnp.zeros(()),
    }
    x_test = jax.random.normal(k[3], (2000, _D))
    return teacher, x_test, _mlp(teacher, x_test)


def _student(key):
    # The paper's init: hidden weights N(0, 1) (biases too), output weights 0.
    k1, k2 = jax.random.split(key)
    return {
        "w1": jax.random.normal(k1, (_D, _H)),
        "b1": jax.random.normal(k2, (_H,)),
        "w2": jnp.zeros((_H,)),
        "b2": jnp.zeros(()),
    }


def _mlp_run(opt, seed, fp, problem):
    """Final test loss ½E(f − f*)²; the seed fixes the init and the sample stream,
    which every optimizer shares. ``problem`` is built outside ``jit`` (inside,
    XLA would constant-fold the test set's RNG, which compiles slowly)."""
    teacher, x_test, y_test = problem
    key_init, key_data = jax.random.split(jax.random.key(seed))
    grad = jax.grad(lambda p, x, y: 0.5 * (_mlp(p, x) - y) ** 2)
    params = _student(key_init)
    state = opt.init(params)

    def body(carry, k):
        params, state = carry
        kx, kn = jax.random.split(k)
        x = jax.random.normal(kx, (_D,))
        y = _mlp(teacher, x) + _NOISE * jax.random.normal(kn, ())
        extra = {"grads_at_anchor": grad(state.anchor, x, y)} if fp else {}
        updates, state = opt.update(grad(params, x, y), state, params, **extra)
        return (optax.apply_updates(params, updates), state), None

    (params, _), _ = jax.lax.scan(
        body, (params, state), jax.random.split(key_data, _STEPS)
    )
    return 0.5 * jnp.mean((_mlp(params, x_test) - y_test) ** 2)


@pytest.mark.slow
def test_online_mlp_regression_matches_best_constant_step_size():
    lrs = 2.0 ** jnp.arange(-10, 1)  # 2⁻¹⁰ … 1: the top two diverge

    problem = _teacher_and_test_set()

    # Seeds, step-sizes and the problem are jit *arguments*: as constants XLA
    # would constant-fold all the RNG (slow compiles).
    @jax.jit
    def grid_losses(lrs, seeds, problem):
        def per_lr(lr):
            return jax.vmap(lambda s: _mlp_run(optax.sgd(lr), s, False, problem))(seeds)

        return jax.vmap(per_lr)(lrs)

    @jax.jit
    def fp_losses(seeds, problem):
        return jax.vmap(lambda s: _mlp_run(fixed_point(), s, True, problem))(seeds)

    grid = np.nan_to_num(np.asarray(grid_losses(lrs, SEEDS, problem)), nan=np.inf)
    grid = grid.mean(axis=1)
    fp_loss = float(np.mean(fp_losses(SEEDS, problem)))
    best, median = float(np.min(grid)), float(np.median(grid))
    # Sanity of the problem: a real interior optimum, finite at the optimum.
    assert math.isfinite(best) and int(np.argmin(grid)) not in (0, len(lrs) - 1)
    assert fp_loss <= 1.3 * best, (fp_loss, best, grid)
    assert fp_loss < median, (fp_loss, median)
