"""Action spaces: sample/contains/check, and the check at each env's boundary.

Concrete actions of the wrong dtype, shape or range raise an error naming the
space; under jit the dtype and shape are still checked (they are static), a
discrete index outside [0, n) is clipped and a non-finite continuous action
is flagged by the environment's own non-finite handling.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from acerjax.envs.base import BoxActions, DiscreteActions
from acerjax.envs.octopus import OctopusArm

DISCRETE = OctopusArm()
CONTINUOUS = OctopusArm(actions="continuous")
PARAMS = DISCRETE.default_params
_step = jax.jit(DISCRETE.step)
_cstep = jax.jit(CONTINUOUS.step)


def _state(env=DISCRETE):
    return env.reset_to(PARAMS, jnp.asarray([5.0, 3.0], jnp.float32))[1]


# --- the spaces ------------------------------------------------------------------


def test_discrete_sample_covers_every_action_and_only_those():
    space = DiscreteActions(6)
    draws = jax.vmap(space.sample)(jax.random.split(jax.random.key(0), 600))
    assert draws.dtype == jnp.int32 and draws.shape == (600,)
    assert sorted(set(np.asarray(draws).tolist())) == list(range(6))
    assert bool(jnp.all(jax.vmap(space.contains)(draws)))


def test_box_sample_is_in_range_and_varies():
    space = BoxActions(dim=3, low=-2.0, high=0.5)
    draws = jax.vmap(space.sample)(jax.random.split(jax.random.key(1), 500))
    assert draws.shape == (500, 3)
    assert float(draws.min()) >= -2.0 and float(draws.max()) <= 0.5
    assert float(draws.std()) > 0.5  # uniform on a width of 2.5: std 0.72
    assert bool(jnp.all(jax.vmap(space.contains)(draws)))
    assert not bool(space.contains(jnp.array([0.0, 0.0, 0.6])))
    assert not bool(space.contains(jnp.zeros(2)))


@pytest.mark.parametrize(
    ("action", "error", "match"),
    [
        (jnp.zeros(6), TypeError, r"DiscreteActions\(n=6\).*float32 array of shape"),
        (jnp.float32(2.0), TypeError, r"DiscreteActions\(n=6\).*integer index"),
        (jnp.array(True), TypeError, r"DiscreteActions\(n=6\)"),
        (jnp.zeros(2, jnp.int32), ValueError, r"DiscreteActions\(n=6\).*scalar"),
        (7, ValueError, r"DiscreteActions\(n=6\): action 7 is out of range"),
        (-1, ValueError, r"action -1 is out of range \[0, 6\)"),
    ],
)
def test_discrete_check_rejects_concrete_bad_actions(action, error, match):
    with pytest.raises(error, match=match):
        DiscreteActions(6).check(action)


@pytest.mark.parametrize(
    ("action", "error", "match"),
    [
        (jnp.zeros(29), ValueError, r"BoxActions\(dim=30.*shape \(30,\)"),
        (jnp.zeros((1, 30)), ValueError, r"BoxActions\(dim=30"),
        (jnp.zeros(30, bool), TypeError, r"BoxActions\(dim=30.*real vector"),
        (jnp.full(30, jnp.nan), ValueError, r"BoxActions\(dim=30.*not finite"),
    ],
)
def test_box_check_rejects_concrete_bad_actions(action, error, match):
    with pytest.raises(error, match=match):
        BoxActions(30, 0.0, 1.0).check(action)


# --- at the octopus arm's boundary --------------------------------------------------


def test_a_float_action_on_the_discrete_arm_names_the_space():
    # Before the check this failed deep inside ("cannot reshape array ...").
    with pytest.raises(TypeError, match=r"DiscreteActions\(n=6\)"):
        DISCRETE.step(jax.random.key(0), _state(), jnp.zeros(6), PARAMS)
    with pytest.raises(TypeError, match=r"DiscreteActions\(n=6\)"):
        _step(jax.random.key(0), _state(), jnp.zeros(6), PARAMS)  # at trace time


def test_an_out_of_range_action_is_refused_eagerly_and_clipped_under_jit():
    state = _state()
    with pytest.raises(ValueError, match=r"DiscreteActions\(n=6\): action 7"):
        DISCRETE.step(jax.random.key(0), state, 7, PARAMS)
    for bad, nearest in ((7, 5), (-3, 0)):
        out = _step(jax.random.key(0), state, jnp.int32(bad), PARAMS)
        ref = _step(jax.random.key(0), state, jnp.int32(nearest), PARAMS)
        for a, b in zip(jax.tree.leaves(out), jax.tree.leaves(ref), strict=True):
            np.testing.assert_array_equal(a, b)


def test_continuous_arm_checks_shape_and_flags_nan_under_jit():
    state = _state(CONTINUOUS)
    with pytest.raises(ValueError, match=r"BoxActions\(dim=30"):
        _cstep(jax.random.key(0), state, jnp.zeros(6), PARAMS)
    nan = jnp.full(30, jnp.nan).at[0].set(0.5)
    with pytest.raises(ValueError, match="not finite"):
        CONTINUOUS.step(jax.random.key(0), state, nan, PARAMS)
    _, new, reward, terminated, _, info = _cstep(jax.random.key(0), state, nan, PARAMS)
    assert bool(info["nonfinite"]) and bool(terminated)
    assert float(reward) == float(PARAMS.failure_reward)
    np.testing.assert_array_equal(new.positions, state.positions)


def test_sampled_actions_step_the_arm():
    key_action, key_step = jax.random.split(jax.random.key(3))
    action = DISCRETE.action_space.sample(key_action)
    obs, *_ = _step(key_step, _state(), action, PARAMS)
    assert obs.shape == (DISCRETE.observation_size,)
