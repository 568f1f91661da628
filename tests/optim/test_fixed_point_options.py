"""The reconstructed options as names (chosen when traced) or codes (selects).

A study puts learners with different options on one learner axis: their
options are codes, one per learner, and the update picks each learner's
formula by selects. That must give the same bits as the name does.
"""

import itertools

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
from acerjax.optim.fixed_point import check_hyperparams
from acerjax.optim.fixed_point_options import OPTION_CHOICES

CURVATURE = jnp.array([1.0, 8.0, 30.0])
COMBINATIONS = list(itertools.product(*OPTION_CHOICES.values()))  # 12


def _run(hp, steps=120):
    """The pure path on a noisy quadratic; the trace of β and θ*."""
    noise = 0.1 * jax.random.normal(jax.random.key(0), (steps, 3))

    def body(state, xi):
        params = fixed_point_params(state)
        grad = lambda p: CURVATURE * (p - xi)
        _, state = fixed_point_step(state, grad(params), grad(state.anchor), hp)
        return state, (state.step_size, state.scale)

    return jax.lax.scan(body, fixed_point_init(jnp.ones(3), hp), noise)


def _named(combination):
    return FixedPointHyperParams(
        k0=1, **dict(zip(OPTION_CHOICES, combination, strict=True))
    )


@pytest.fixture(scope="module")
def named_runs():
    """Each combination by name; the numeric leaves traced, as with codes."""

    def run(combination):
        names = dict(zip(OPTION_CHOICES, combination, strict=True))
        fn = jax.jit(lambda hp: _run(hp.replace(**names)))
        return fn(_named(combination).coded())

    return [run(c) for c in COMBINATIONS]


def _leaves_equal(got, want):
    for g, w in zip(jax.tree.leaves(got), jax.tree.leaves(want), strict=True):
        np.testing.assert_array_equal(g, w)


def test_a_code_gives_the_bits_of_its_name(named_runs):
    run = jax.jit(_run)  # the codes are traced: one program for all
    for combination, expected in zip(COMBINATIONS, named_runs, strict=True):
        _leaves_equal(run(_named(combination).coded()), expected)
    # The options matter on this problem: the step-size traces differ.
    traces = {tuple(np.asarray(t[1][0]).tolist()) for t in named_runs}
    assert len(traces) > len(COMBINATIONS) // 2


def test_every_combination_in_one_batch_equals_its_own_run(named_runs):
    batch = jax.tree.map(
        lambda *x: jnp.stack(x), *(_named(c).coded() for c in COMBINATIONS)
    )
    coded = jax.jit(jax.vmap(_run))(batch)
    for i, expected in enumerate(named_runs):
        for got, want in zip(
            jax.tree.leaves(coded), jax.tree.leaves(expected), strict=True
        ):
            if jnp.issubdtype(want.dtype, jnp.integer):
                np.testing.assert_array_equal(got[i], want)
            else:  # vmap may reorder a 3-term sum: last-bit differences
                np.testing.assert_allclose(got[i], want, rtol=1e-6, atol=0)


def test_coded_keeps_codes_and_numbers():
    hp = FixedPointHyperParams(alpha0=0.4, scaling="current", increment="exp").coded()
    assert (float(hp.scaling), float(hp.hbar_floor), float(hp.increment)) == (
        2.0,
        0.0,
        1.0,
    )
    assert hp.alpha0 == 0.4 and hp.coded() == hp


@pytest.mark.parametrize(
    "field, value",
    [("scaling", "mean"), ("scaling", 3), ("hbar_floor", 0.5), ("increment", -1)],
)
def test_bad_option_names_the_field(field, value):
    with pytest.raises(ValueError, match=f"^{field} must be one of"):
        check_hyperparams(FixedPointHyperParams(**{field: value}))
