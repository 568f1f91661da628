"""The randomised truncated coefficient (eqs. 8, 9) and the K ~ Geom(ρ) draw.

Expected values come from an independent plain-Python loop over the window
(``acer_reference.coefficient_loop``), written directly from the paper's sum,
and from hand computation where stated.
"""

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from acer_reference import coefficient_loop

from acerjax.acer import (
    CoefficientSum,
    accumulate_coefficient,
    k_max_for_tail,
    randomized_truncated_coefficient,
    truncation_from_bits,
)

W = 6


@functools.cache
def _jitted():
    return jax.jit(randomized_truncated_coefficient, static_argnames=())


def _window(seed):
    rng = np.random.default_rng(seed)
    return dict(
        rewards=rng.normal(size=W).astype(np.float32),
        values=rng.normal(size=W).astype(np.float32),
        next_values=rng.normal(size=W).astype(np.float32),
        ratios=rng.uniform(0.3, 2.5, size=W).astype(np.float32),
        terminated=np.zeros(W, bool),
        ended=np.zeros(W, bool),
    )


def _check(win, K, gamma=0.9, alpha=0.8, b=2.0):
    got = _jitted()(**win, K=K, gamma=gamma, alpha=alpha, b=b)
    want = coefficient_loop(**win, K=K, gamma=gamma, alpha=alpha, b=b)
    np.testing.assert_allclose(float(got), want, rtol=2e-5, atol=2e-6)
    return float(got)


def test_hand_computed_two_step_window():
    # r = (1, 1), V = V' = 0, ratios 1, ended after 1: z = 1 + α·1 = 1.5 (α = 0.5).
    z = randomized_truncated_coefficient(
        jnp.array([1.0, 1.0]),
        jnp.zeros(2),
        jnp.zeros(2),
        jnp.ones(2),
        jnp.array([False, False]),
        jnp.array([False, True]),
        5,
        gamma=0.9,
        alpha=0.5,
        b=2.0,
    )
    assert float(z) == pytest.approx(1.5)


@pytest.mark.parametrize("K", [0, 1, 3, W - 1, W + 10])
def test_truncation_by_K_and_by_window(K):
    win = _window(0)
    z = _check(win, K)
    if K >= W - 1:  # the window stops the sum: larger K changes nothing
        assert z == pytest.approx(_check(win, W - 1))


def test_episode_end_by_termination():
    win = _window(1)
    win["terminated"][2] = True
    win["ended"][2] = True
    z = _check(win, K=W)
    # Changing anything after the end, or the next value of the terminal
    # tuple, must not change z.
    win2 = {k: v.copy() for k, v in win.items()}
    win2["rewards"][3:] += 100.0
    win2["next_values"][2] += 100.0
    assert _check(win2, K=W) == pytest.approx(z)


def test_truncation_bootstraps_and_stops():
    win = _window(2)
    win["ended"][1] = True  # time-limit cut after tuple 1: not terminated
    z = _check(win, K=W)
    win2 = {k: v.copy() for k, v in win.items()}
    win2["next_values"][1] += 1.0  # bootstrapped: z moves by γ α¹ min(Π, b)
    prod = min(float(win["ratios"][0] * win["ratios"][1]), 2.0)
    assert _check(win2, K=W) == pytest.approx(z + 0.9 * 0.8 * prod, rel=1e-5)
    win2["rewards"][2:] += 100.0
    assert _check(win2, K=W) == pytest.approx(z + 0.9 * 0.8 * prod, rel=1e-5)


def test_newest_tuple_end_is_an_ended_flag():
    win = _window(3)
    win["ended"][4] = True
    _check(win, K=W)


def test_clipping_by_b():
    win = _window(4)
    win["ratios"][:] = 3.0  # products 3, 9, 27, …: all clipped at b
    z = _check(win, K=W, b=2.0)
    d = (win["rewards"] + 0.9 * win["next_values"] - win["values"]).astype(np.float64)
    assert z == pytest.approx(float(np.sum(0.8 ** np.arange(W) * d * 2.0)), rel=1e-5)


def test_product_dips_below_one_after_exceeding_b():
    win = _window(5)
    win["ratios"][:] = np.array([3.0, 0.1, 4.0, 0.5, 1.0, 2.0], np.float32)
    _check(win, K=W, b=2.0)


@pytest.mark.parametrize("seed", range(10))
def test_random_windows(seed):
    win = _window(100 + seed)
    rng = np.random.default_rng(seed)
    win["terminated"] = rng.random(W) < 0.15
    win["ended"] = win["terminated"] | (rng.random(W) < 0.15)
    _check(win, K=int(rng.integers(0, W + 2)), gamma=0.95, alpha=0.9, b=1.5)


def test_log_ratio_form_is_overflow_safe():
    # Π ratios = e^200 · e^-200: the plain product of float32 ratios would be
    # inf · 0 = NaN; the log form gives the exact weight min(e^0, b) = 1.
    win = _window(6)
    log_ratios = np.array([200.0, -200.0, 0.0, 0.0, 0.0, 0.0], np.float32)
    z = accumulate_coefficient(
        CoefficientSum.empty(),
        0,
        win["rewards"],
        win["values"],
        win["next_values"],
        log_ratios,
        win["terminated"],
        win["ended"],
        1,
        gamma=0.9,
        alpha=0.8,
        b=2.0,
    ).z
    d = win["rewards"] + 0.9 * win["next_values"] - win["values"]
    assert float(z) == pytest.approx(float(d[0] * 2.0 + 0.8 * d[1] * 1.0), rel=1e-5)


def test_coefficient_is_a_constant_for_gradients():
    win = _window(7)
    grad = jax.grad(
        lambda v: randomized_truncated_coefficient(
            win["rewards"],
            v,
            win["next_values"],
            win["ratios"],
            win["terminated"],
            win["ended"],
            3,
            gamma=0.9,
            alpha=0.8,
            b=2.0,
        )
    )(jnp.asarray(win["values"]))
    assert np.all(np.asarray(grad) == 0.0)


def _draw_truncation(key, rho, k_max):
    return truncation_from_bits(jax.random.bits(key, (), jnp.uint32), rho, k_max)


def test_truncation_distribution_is_geometric():
    rho, n = 0.8, 20_000
    keys = jax.random.split(jax.random.key(0), n)
    k = np.asarray(jax.vmap(lambda key: _draw_truncation(key, rho, 41))(keys))
    assert k.min() >= 0 and k.max() <= 41
    for m in range(6):
        p = (1 - rho) * rho**m  # P(K = m), footnote 1 of the paper
        freq = np.mean(k == m)
        assert abs(freq - p) < 4 * math.sqrt(p * (1 - p) / n), (m, freq, p)
    # E K = ρ / (1 − ρ) = 4 (the clip at 41 changes it by < 1e-3).
    assert abs(k.mean() - 4.0) < 4 * math.sqrt(rho / (1 - rho) ** 2 / n)


def test_truncation_clip_collects_the_tail():
    rho, n, k_max = 0.9, 20_000, 3
    keys = jax.random.split(jax.random.key(1), n)
    k = np.asarray(jax.vmap(lambda key: _draw_truncation(key, rho, k_max))(keys))
    p = rho**k_max  # P(K ≥ 3) = ρ³, all mapped to 3
    assert abs(np.mean(k == k_max) - p) < 4 * math.sqrt(p * (1 - p) / n)
    assert np.all(np.asarray(_draw_truncation(jax.random.key(2), 0.0, 5)) == 0)


@pytest.mark.parametrize("rho", [0.5, 0.8, 0.9, 0.95])
def test_k_max_for_tail_is_minimal(rho):
    m = k_max_for_tail(rho, 1e-4)
    assert rho ** (m + 1) < 1e-4 <= rho**m  # P(K > m) = ρ^(m+1)
