"""fixed_point.update warns, outside jit, about the two misuses it can see."""

import warnings

import jax
import jax.numpy as jnp
import optax
import pytest

from acerjax.optim import chain_at_anchor, fixed_point, value_and_grads_at_anchor


def _loss(params, x):
    # Steep: ‖g‖ ≫ 1 near the start, so a clip at 1 is active.
    return 50.0 * jnp.sum((params - 3.0 - 0.1 * x) ** 2)


def _run(opt, steps=4, edit=None):
    params = jnp.zeros(3)
    state = opt.init(params)
    for x in jax.random.normal(jax.random.key(0), (steps, 3)):
        _, g, g_anchor = value_and_grads_at_anchor(_loss, params, state, x)
        updates, state = opt.update(g, state, params, grads_at_anchor=g_anchor)
        params = optax.apply_updates(params, updates)
        if edit is not None:
            params = edit(params)
    return params, state


def test_plain_chain_with_a_clip_warns_and_names_chain_at_anchor():
    opt = optax.chain(optax.clip_by_global_norm(1.0), fixed_point())
    with pytest.warns(UserWarning, match="use acerjax.chain_at_anchor"):
        _run(opt)


@pytest.mark.parametrize(
    "make",
    [
        lambda: fixed_point(),
        lambda: chain_at_anchor(optax.clip_by_global_norm(1.0), fixed_point()),
        lambda: chain_at_anchor(optax.add_decayed_weights(1e-2), fixed_point()),
        lambda: optax.chain(optax.scale(1.0), fixed_point()),  # g unchanged
    ],
)
def test_correct_use_does_not_warn(make):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        _run(make())


def test_params_changed_between_updates_warn_that_they_are_overwritten():
    with pytest.warns(UserWarning, match="overwritten"):
        _run(fixed_point(), edit=lambda p: jnp.clip(p, 0.0, 0.01))


def test_under_jit_nothing_is_checked():
    # The checks need concrete values; a traced update stays callback-free.
    opt = optax.chain(optax.clip_by_global_norm(1.0), fixed_point())
    params = jnp.zeros(3)
    g = jnp.full(3, 10.0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        jax.jit(lambda s: opt.update(g, s, params, grads_at_anchor=g))(opt.init(params))
