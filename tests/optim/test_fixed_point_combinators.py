"""fixed_point inside Optax's combinators and wrappers, checkpointed with orbax,
and its errors on a wrong grads_at_anchor (after optax/contrib/_common_test.py)."""

import jax
import jax.numpy as jnp
import optax
import orbax.checkpoint as ocp
import pytest
from optax._src import test_utils

from acerjax.optim import fixed_point, value_and_grads_at_anchor

# Two groups with a separable loss, so each group's fixed point can be compared
# with a standalone one on that group alone.
_PARAMS = {
    "actor": {"w": jnp.zeros(3), "b": jnp.zeros((), jnp.float32)},
    "critic": {"w": jnp.zeros((2, 2))},
}
_TARGET = {
    "actor": {"w": jnp.array([1.0, -2.0, 0.5]), "b": jnp.array(3.0)},
    "critic": {"w": jnp.array([[1.0, 4.0], [-1.0, 0.5]])},
}
_CURVATURE = {
    "actor": {"w": jnp.array([1.0, 5.0, 2.0]), "b": jnp.array(8.0)},
    "critic": {"w": jnp.array([[2.0, 9.0], [1.0, 3.0]])},
}
_LABELS = {"actor": "actor", "critic": "critic"}


def _loss(params, key):
    """½ Σ a (θ − target − 0.1 ξ)², ξ ~ N(0, 1) per coordinate (one sample)."""
    leaves, treedef = jax.tree.flatten(params)
    keys = jax.tree.unflatten(treedef, list(jax.random.split(key, len(leaves))))
    terms = jax.tree.map(
        lambda p, t, a, k: jnp.sum(
            0.5 * a * (p - t - 0.1 * jax.random.normal(k, p.shape)) ** 2
        ),
        params,
        _TARGET,
        _CURVATURE,
        keys,
    )
    return sum(jax.tree.leaves(terms))


def _step(opt, params, state, key):
    _, g, g_anchor = value_and_grads_at_anchor(_loss, params, state, key)
    updates, state = opt.update(g, state, params, grads_at_anchor=g_anchor)
    return optax.apply_updates(params, updates), state


def _run(opt, keys, params=None, state=None):
    params = _PARAMS if params is None else params
    state = opt.init(params) if state is None else state

    def body(carry, key):
        return _step(opt, *carry, key), None

    return jax.lax.scan(body, (params, state), keys)[0]


_KEYS = jax.random.split(jax.random.key(0), 120)


def test_inside_chain_equals_alone():
    params, state = jax.jit(lambda: _run(fixed_point(), _KEYS))()
    chained = optax.chain(optax.scale(1.0), fixed_point(), optax.scale(1.0))
    c_params, c_state = jax.jit(lambda: _run(chained, _KEYS))()
    test_utils.assert_trees_all_equal(c_state[1], state)
    test_utils.assert_trees_all_equal(c_params, params)
    assert int(state.num_periods) > 3 and int(state.num_halvings) > 0


@pytest.mark.parametrize("mask_extra_args", [False, True])
def test_multi_transform_groups_equal_standalone_fixed_points(mask_extra_args):
    # The paper's actor/critic split: one module per group, its own α₀. The
    # anchor gradient may come as the full tree (the fixed point drops the
    # other group's part) or masked by multi_transform.
    opt = optax.multi_transform(
        {"actor": fixed_point(0.2), "critic": fixed_point(0.3)},
        _LABELS,
        mask_compatible_extra_args=mask_extra_args,
    )
    _, state = jax.jit(lambda: _run(opt, _KEYS))()
    for group, alpha0 in (("actor", 0.2), ("critic", 0.3)):
        # The loss is separable, so the group alone sees the same gradients.
        def alone(params, key, group=group):
            return _loss({**_PARAMS, group: params}, key)

        single = fixed_point(alpha0)

        def body(carry, key, single=single, alone=alone):
            params, s = carry
            g, g_anchor = jax.grad(alone)(params, key), jax.grad(alone)(s.anchor, key)
            u, s = single.update(g, s, params, grads_at_anchor=g_anchor)
            return (optax.apply_updates(params, u), s), None

        (_, ref), _ = jax.jit(
            lambda body=body, group=group, single=single: jax.lax.scan(
                body, (_PARAMS[group], single.init(_PARAMS[group])), _KEYS
            )
        )()
        inner = state.inner_states[group].inner_state
        test_utils.assert_trees_all_close(inner.anchor[group], ref.anchor, rtol=1e-6)
        assert int(inner.num_halvings) == int(ref.num_halvings)
        assert int(inner.num_periods) == int(ref.num_periods) > 2
        test_utils.assert_trees_all_close(inner.step_size, ref.step_size, rtol=1e-6)


def test_inject_hyperparams_reads_and_changes_alpha0_on_the_fly():
    opt = optax.inject_hyperparams(
        fixed_point, static_args=("scaling", "hbar_floor", "increment")
    )(alpha0=0.2)
    first, rest = _KEYS[:60], _KEYS[60:]
    params, state = jax.jit(lambda: _run(opt, first))()
    assert float(state.hyperparams["alpha0"]) == pytest.approx(0.2)
    state.hyperparams["alpha0"] = jnp.asarray(0.8)  # the state's own dict
    run = jax.jit(lambda p, s: _run(opt, rest, p, s))
    p_high, s_high = run(params, state)
    # Same as a fixed_point(alpha0=0.8) taking over the inner state.
    ref_p, ref_s = jax.jit(
        lambda: _run(fixed_point(0.8), rest, params, state.inner_state)
    )()
    test_utils.assert_trees_all_close(s_high.inner_state, ref_s, rtol=1e-6)
    test_utils.assert_trees_all_close(p_high, ref_p, rtol=1e-6)
    # And α₀ matters: a larger α₀ gives a larger β.
    state.hyperparams["alpha0"] = jnp.asarray(0.2)
    _, s_low = run(params, state)
    assert float(s_high.inner_state.step_size) > float(s_low.inner_state.step_size)


def test_vmap_over_alpha0_under_inject_hyperparams():
    def final_step_size(alpha0):
        opt = optax.inject_hyperparams(
            fixed_point, static_args=("scaling", "hbar_floor", "increment")
        )(alpha0=alpha0)
        return _run(opt, _KEYS[:80])[1].inner_state.step_size

    alphas = jnp.array([0.1, 0.8])
    betas = jax.jit(jax.vmap(final_step_size))(alphas)
    for alpha0, beta in zip(alphas, betas, strict=True):
        test_utils.assert_trees_all_close(
            beta, _run(fixed_point(float(alpha0)), _KEYS[:80])[1].step_size, rtol=1e-5
        )
    assert float(betas[1]) > float(betas[0])


def test_orbax_restore_mid_training_continues_identically(tmp_path):
    # A multi_transform state (it holds MaskedNodes) round-trips through orbax
    # and the restored run continues bit for bit.
    opt = optax.multi_transform(
        {"actor": fixed_point(0.2), "critic": fixed_point(0.3)}, _LABELS
    )
    first, rest = _KEYS[:50], _KEYS[50:]
    params, state = jax.jit(lambda: _run(opt, first))()
    checkpointer = ocp.StandardCheckpointer()
    checkpointer.save(tmp_path / "ckpt", {"params": params, "opt_state": state})
    checkpointer.wait_until_finished()
    like = {"params": params, "opt_state": opt.init(_PARAMS)}
    restored = checkpointer.restore(tmp_path / "ckpt", like)
    test_utils.assert_trees_all_equal(restored["opt_state"], state)
    assert type(restored["opt_state"]) is type(state)

    run = jax.jit(lambda p, s: _run(opt, rest, p, s))
    uninterrupted = run(params, state)
    resumed = run(restored["params"], restored["opt_state"])
    test_utils.assert_trees_all_equal(resumed, uninterrupted)


# -- Errors naming both trees -----------------------------------------------------


def test_grads_at_anchor_with_a_missing_leaf_names_both_trees():
    opt = fixed_point()
    state = opt.init(_PARAMS)
    g = jax.grad(_loss)(_PARAMS, _KEYS[0])
    partial = {"actor": g["actor"]}
    with pytest.raises(ValueError, match=r"grads_at_anchor: .*\n  updates: ") as info:
        opt.update(g, state, _PARAMS, grads_at_anchor=partial)
    assert "critic" in str(info.value)


def test_grads_at_anchor_with_a_wrong_shape_names_both_trees():
    opt = fixed_point()
    state = opt.init(_PARAMS)
    g = jax.grad(_loss)(_PARAMS, _KEYS[0])
    wrong = {**g, "critic": {"w": jnp.zeros((4,))}}
    with pytest.raises(ValueError, match=r"\(4,\).*\n  updates: .*\(2, 2\)"):
        opt.update(g, state, _PARAMS, grads_at_anchor=wrong)


def test_updates_not_matching_the_state_names_both_trees():
    opt = fixed_point()
    state = opt.init(_PARAMS)
    g = jax.grad(_loss)(_PARAMS, _KEYS[0])["actor"]
    with pytest.raises(ValueError, match=r"updates: .*\n  state.anchor: "):
        opt.update(g, state, _PARAMS["actor"], grads_at_anchor=g)


def test_missing_grads_at_anchor_inside_chain_and_multi_transform():
    g = jax.grad(_loss)(_PARAMS, _KEYS[0])
    for opt in (
        optax.chain(optax.clip_by_global_norm(1.0), fixed_point()),
        optax.multi_transform(
            {"actor": fixed_point(), "critic": optax.sgd(0.1)}, _LABELS
        ),
    ):
        with pytest.raises(TypeError, match="grads_at_anchor"):
            opt.update(g, opt.init(_PARAMS), _PARAMS)
