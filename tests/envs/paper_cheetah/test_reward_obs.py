"""Observation and reward of the paper's half-cheetah against dotRL's recordings.

The golden sequences (tests/data/halfcheetah_dotrl, README there) store, per
control step, dotRL's observation, reward and full internal state. The
observation is an exact function of the state, and the reward is one too
except for the sub-step clipping penalty, which only the physics knows:
``rewards[t] = clip_penalty(t) + terms(internal[t+1])`` with the penalty 0 on
every step but the ``steps_with_nonzero_clip_penalty`` ones of
``sequences.json``, and negative there.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from golden import SEQUENCES, load_sequence

from acerjax.envs.paper_cheetah import (
    NAMES,
    RewardParams,
    raw_observation,
    reward_terms,
    soft_step,
    standardize,
    state_ok,
)
from acerjax.envs.paper_cheetah.observation import OBS_MEAN, OBS_STD
from acerjax.envs.paper_cheetah.walker import state_from_internal


@pytest.fixture(scope="module")
def functions():
    """Observation and reward of a batch of states, jitted once for the module."""

    def obs_and_reward(states):
        raw = jax.vmap(raw_observation)(states)
        terms = jax.vmap(reward_terms, in_axes=(0, None))(states, RewardParams())
        bad = ~jax.vmap(state_ok)(raw)
        zero = jnp.zeros(raw.shape[0], raw.dtype)
        return raw, jax.vmap(lambda t, c, b: t.total(c, b))(terms, zero, bad)

    return jax.jit(obs_and_reward)


@pytest.fixture(scope="module")
def recomputed(functions):
    """name -> (sequence, obs [T+1, 31], reward terms without clip penalty [T+1])."""
    out = {}
    for name in SEQUENCES:
        seq = load_sequence(name)
        states = state_from_internal(seq.internal, seq.internal_names)
        raw, reward = functions(states)
        out[name] = (seq, np.asarray(raw), np.asarray(reward))
    return out


def test_names_follow_the_recording():
    # The recorder names the trunk columns with their formulas ("trunk.y=...").
    seq = load_sequence("zero_a")
    assert [n.split("=")[0] for n in seq.obs_names] == list(NAMES)


@pytest.mark.parametrize("name", SEQUENCES)
def test_observation_is_the_recorded_one(recomputed, name):
    seq, raw, _ = recomputed[name]
    assert raw.shape == seq.obs.shape == (501, 31)
    # dotRL computes the same formulas in double precision: equal to rounding.
    np.testing.assert_allclose(raw, seq.obs, rtol=0, atol=1e-12)


@pytest.mark.parametrize("name", SEQUENCES)
def test_reward_is_the_recorded_one_up_to_the_clip_penalty(recomputed, name):
    seq, _, terms = recomputed[name]
    residual = seq.rewards - terms[1:]  # = the clip penalty of each step
    stats = seq.stats["checks"]
    # Equal to rounding where the clip penalty is 0 (the terms are added in
    # C#'s order; XLA's fused multiply-adds move the last bit), negative on
    # exactly the recorded steps with a penalty.
    assert residual.max() <= 1e-14
    penalised = int(np.count_nonzero(residual < -1e-14))
    assert penalised == stats["steps_with_nonzero_clip_penalty"]
    np.testing.assert_allclose(residual.min(), stats["reward_residual_min"], atol=1e-14)


def test_soft_step_is_dotrls_piecewise_quadratic():
    # SoftStep01 of HalfCheetah.cs, evaluated by hand.
    x = np.array([-0.5, 0.0, 0.1, 0.5, 0.6, 0.999, 1.0, 3.0, np.nan])
    expected = np.array(
        [0.0, 0.0, 0.02, 0.5, 1 - 2 * 0.16, 1 - 2 * 1e-6, 1.0, 1.0, 1.0]
    )
    np.testing.assert_allclose(soft_step(jnp.asarray(x)), expected, rtol=1e-12)


def test_state_ok_is_is_state_ok():
    ok = np.zeros(31)
    assert bool(state_ok(jnp.asarray(ok)))
    for bad in (np.nan, np.inf, -np.inf, 1e6 + 1, -2e6):
        raw = ok.copy()
        raw[7] = bad
        assert not bool(state_ok(jnp.asarray(raw))), bad
    ok[3] = -1e6  # the bound itself is fine (|s| > 1e6 is bad)
    assert bool(state_ok(jnp.asarray(ok)))


def test_standardize_uses_dotrls_averages_and_deviations():
    seq = load_sequence("zero_a")
    std = np.asarray(standardize(jnp.asarray(seq.obs[0])))
    np.testing.assert_allclose(std, (seq.obs[0] - OBS_MEAN) / OBS_STD, rtol=1e-15)
    # GetEnvironmentDescription: trunk height 0.6 ± 0.2, link ω 0 ± 6.
    assert (OBS_MEAN[3], OBS_STD[3], OBS_STD[12], OBS_STD[30]) == (0.6, 0.2, 6, 6)
