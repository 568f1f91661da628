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
