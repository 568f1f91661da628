"""Exact oracles of the fixed-point method (docs/fixed_point.md §4), NumPy reference.

On a noise-free 1-d quadratic J = aθ²/2 with n_min = 2 every period has n = 2:
after two samples from θ*, G* = 2aθ*, G = aθ*(2 − βa), so
‖G − G*‖² = (βa)²(aθ*)² and h = 4(aθ*)²; a halving fires exactly when
βa > 2√κ, and Δ = ‖G*‖²(α₀ − (βa)²/4) vanishes at βa = 2√α₀.
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from acerjax.optim import (
    FixedPointHyperParams,
    fixed_point_init,
    fixed_point_params,
    fixed_point_step,
)


def _run_quadratic(a, hp, steps, restart_below=None, theta0=1.0):
    """Runs the pure path on J = aθ²/2; optionally restarts θ* := θ₀ at a period
    boundary once |θ*| < restart_below·|θ₀| (so gradients never underflow)."""
    theta0 = jnp.float32(theta0)

    def body(state, _):
        if restart_below is not None:
            restart = (state.count == 0) & (
                jnp.abs(state.anchor) < restart_below * jnp.abs(theta0)
            )
            state = state._replace(anchor=jnp.where(restart, theta0, state.anchor))
        else:
            restart = jnp.array(False)
        params = fixed_point_params(state)
        _, state = fixed_point_step(state, a * params, a * state.anchor, hp)
        trace = {
            "step_size": state.step_size,
            "count": state.count,
            "num_periods": state.num_periods,
            "scale_ratio": state.scale_ratio,
            "restart": restart,
        }
        return state, trace

    run = jax.jit(lambda s: jax.lax.scan(body, s, length=steps))
    return run(fixed_point_init(theta0, hp))


@pytest.mark.parametrize("a", [3.0, 10.0, 37.0, 100.0, 1e3, 1e5])
@pytest.mark.parametrize("kappa0", [0.5, 0.25])
def test_number_of_halvings_from_blind_start(a, kappa0):
    # Oracle: halvings during the k0 tightened periods until βa ≤ 2√κ₀, i.e.
    # ⌈log₂(a / (2√κ₀))⌉ from β₀ = 1; later updates never push βa back above 2.
    hp = FixedPointHyperParams(kappa0=kappa0)
    state, trace = _run_quadratic(a, hp, steps=400, restart_below=1e-4)
    expected = max(0, math.ceil(math.log2(a / (2.0 * math.sqrt(kappa0)))))
    assert int(state.num_halvings) == expected
    # Every completed period has exactly n = 2 samples.
    assert int(jnp.max(trace["count"])) <= 1
    assert float(state.prev_period_length) == 2.0
    assert int(state.num_periods) > 100


@pytest.mark.parametrize("scaling", ["decay", "current"])
@pytest.mark.parametrize("alpha0", [0.1, 0.2, 0.3])
def test_step_size_converges_to_two_sqrt_alpha0(scaling, alpha0):
    # Oracle: Δ = 0 at βa = 2√α₀ (module docstring); with an h̄ that follows
    # ‖G*‖², k0 = 0 and θ restarted when converged, aβ → 2√α₀.
    a = 10.0
    hp = FixedPointHyperParams(alpha0=alpha0, k0=0, scaling=scaling)
    state, trace = _run_quadratic(a, hp, steps=3000, restart_below=1e-4)
    assert int(jnp.sum(trace["restart"])) > 100
    np.testing.assert_allclose(
        a * float(state.step_size), 2 * math.sqrt(alpha0), rtol=1e-4
    )


@pytest.mark.parametrize("alpha0", [0.1, 0.2, 0.3])
def test_max_scaling_freezes_when_anchor_gradient_shrinks(alpha0):
    # With `max`, h̄ keeps the largest ‖G*‖²/(1−α₁) ever seen; ‖G*‖² here shrinks
    # by (1−βa)⁴ per period, so after the first periods Δ/h̄ ≈ 0: β freezes away
    # from 2√α₀ and the logged ‖G*‖²(1−α₁)/h̄ collapses.
    a = 10.0
    hp = FixedPointHyperParams(alpha0=alpha0, k0=0, scaling="max")
    state, trace = _run_quadratic(a, hp, steps=2000)
    beta = np.asarray(trace["step_size"])
    assert np.all(np.isfinite(beta))
    np.testing.assert_allclose(beta[-1], beta[100], rtol=1e-6)
    assert abs(a * beta[-1] - 2 * math.sqrt(alpha0)) > 0.03
    assert float(state.scale_ratio) < 1e-3


def test_max_scaling_moves_only_on_periods_after_a_restart():
    # Beyond the oracles of docs/fixed_point.md §4: under the restart protocol
    # above, `max` does not stay frozen. Each restart brings ‖G*‖² back to its
    # historical maximum, so the period right after it makes one damped update;
    # β then still converges to 2√α₀, ~10x more slowly than `current`.
    a, alpha0 = 10.0, 0.2
    hp = FixedPointHyperParams(alpha0=alpha0, k0=0, scaling="max")
    state, trace = _run_quadratic(a, hp, steps=3000, restart_below=1e-4)
    np.testing.assert_allclose(
        a * float(state.step_size), 2 * math.sqrt(alpha0), rtol=1e-5
    )
    ratio = np.asarray(trace["scale_ratio"])
    ended = np.diff(np.asarray(trace["num_periods"]), prepend=0) > 0
    assert np.mean(ratio[ended] > 0.5) < 0.5  # most periods are frozen


# -- Algorithm 3 (docs/fixed_point.md §2) in NumPy, float64, written apart. --


def _reference_fixed_point(
    grad_fn,
    theta0,
    samples,
    *,
    alpha0=0.2,
    alpha1=0.9,
    alpha2=0.5,
    beta0=1.0,
    k0=3,
    kappa0=0.5,
    n_min=2,
    growth=1.5,
    eps=1e-12,
):
    theta0 = np.asarray(theta0, np.float64)
    theta_star, theta, beta = theta0.copy(), theta0.copy(), beta0
    L = M = Lp = Mp = 0.0
    k, n_prev, hbar, halvings = 0, math.inf, 0.0, 0

    def start():
        return 0, np.zeros_like(theta0), np.zeros_like(theta0), 0.0

    n, G, Gs, h = start()
    betas, thetas = [], []
    for xi in samples:
        gs, g = grad_fn(theta_star, xi), grad_fn(theta, xi)
        L, M, Lp, Mp = L + gs @ gs, M + 1, Lp + gs @ Gs, Mp + n
        n, G, Gs = n + 1, G + g, Gs + gs
        theta = theta_star - beta * G
        h = max(h, Gs @ Gs)
        kappa = kappa0 if k < k0 else 1.0
        halve = not (np.sum((G - Gs) ** 2) <= kappa * h)
        if (
            not halve
            and n >= n_min
            and ((Lp > 0 and n >= (L / M) / (Lp / Mp)) or n >= growth * n_prev)
        ):
            S = Gs @ Gs
            proj = Gs * (Gs @ G) / (S + eps * S)
            delta = alpha0 * S - np.sum((Gs - proj) ** 2)
            hbar = max(hbar, S)
            factor = 1.0 + delta / hbar
            if factor <= 0:
                halve = True
            else:
                beta *= factor
                hbar = max(hbar, S / (1 - alpha1))
                L, M, Lp, Mp = alpha2 * L, alpha2 * M, alpha2 * Lp, alpha2 * Mp
                n_prev, k = n, k + 1
                if k <= k0:
                    theta = theta0.copy()
                else:
                    theta_star = theta.copy()
                n, G, Gs, h = start()
        if halve:
            beta, halvings = beta / 2, halvings + 1
            theta = theta_star.copy()
            n, G, Gs, h = start()
        betas.append(beta)
        thetas.append(theta.copy())
    return np.array(betas), np.array(thetas), halvings, k


def test_matches_numpy_reference_on_noisy_quadratic():
    curv = np.array([1.0, 5.0, 20.0])
    rng = np.random.default_rng(0)
    samples = rng.normal(0.0, 0.3, size=(600, 3))
    theta0 = np.array([2.0, -1.0, 0.5])

    def np_grad(theta, xi):
        return curv * (theta - xi)

    betas_ref, thetas_ref, halvings_ref, k_ref = _reference_fixed_point(
        np_grad, theta0, samples
    )

    hp = FixedPointHyperParams()
    c = jnp.asarray(curv, jnp.float32)

    def body(state, xi):
        params = fixed_point_params(state)
        next_params, state = fixed_point_step(
            state, c * (params - xi), c * (state.anchor - xi), hp
        )
        return state, (state.step_size, next_params)

    init = fixed_point_init(jnp.asarray(theta0, jnp.float32), hp)
    state, (betas, thetas) = jax.lax.scan(body, init, jnp.asarray(samples, jnp.float32))
    assert halvings_ref >= 3 and k_ref > 30  # the run exercises both branches
    assert int(state.num_halvings) == halvings_ref
    assert int(state.num_periods) == k_ref
    np.testing.assert_allclose(np.asarray(betas), betas_ref, rtol=1e-4)
    np.testing.assert_allclose(np.asarray(thetas), thetas_ref, rtol=1e-3, atol=1e-4)
