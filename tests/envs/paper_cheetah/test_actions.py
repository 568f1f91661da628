"""PaperHalfCheetah checks its actions at the boundary (BoxActions.check)."""

import jax
import jax.numpy as jnp
import pytest

from acerjax.envs.paper_cheetah import PaperHalfCheetah


def test_wrong_shape_dtype_or_nan_names_the_space():
    env = PaperHalfCheetah()
    params = env.default_params
    _, state = env.reset(jax.random.key(0), params)
    key = jax.random.key(1)
    with pytest.raises(ValueError, match=r"BoxActions\(dim=6.*got a float64 array"):
        env.step(key, state, jnp.zeros(5), params)
    with pytest.raises(TypeError, match=r"BoxActions\(dim=6"):
        env.step(key, state, jnp.zeros(6, bool), params)
    with pytest.raises(ValueError, match=r"BoxActions\(dim=6.*not finite"):
        env.step(key, state, jnp.full(6, jnp.inf), params)
    # Shapes are static: also refused while tracing.
    with pytest.raises(ValueError, match=r"BoxActions\(dim=6"):
        jax.jit(env.step)(key, state, jnp.zeros(7), params)


def test_under_jit_a_nan_action_ends_the_episode_as_a_bad_state():
    # Values are unknown while tracing: the NaN reaches the dynamics, whose
    # bad state terminates the step and keeps the previous state.
    env = PaperHalfCheetah()
    params = env.default_params
    obs, state = env.reset(jax.random.key(0), params)
    nan = jnp.zeros(6).at[2].set(jnp.nan)
    new_obs, new_state, reward, terminated, _, info = jax.jit(env.step)(
        jax.random.key(1), state, nan, params
    )
    assert bool(terminated) and bool(jnp.isfinite(reward))
    same = jax.tree.map(
        lambda a, b: bool(jnp.all(a == b)), new_state.walker, state.walker
    )
    assert all(jax.tree.leaves(same))  # the previous state is kept
    assert bool(jnp.allclose(new_obs, obs))  # eager reset vs jitted step: rounding
    assert bool(info["bad_state"])
