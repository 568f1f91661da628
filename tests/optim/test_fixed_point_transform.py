"""Optax-style battery for `fixed_point` (after optax/contrib/_common_test.py),
plus equivalence checks: Optax path == pure path, vmap == loops, seeds."""

import dataclasses
import doctest
import importlib

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from optax._src import test_utils

from acerjax.optim import (
    FixedPointHyperParams,
    FixedPointState,
    fixed_point,
    fixed_point_init,
    fixed_point_params,
    fixed_point_step,
)

# A flax-like nested parameter dict with mixed shapes.
_TARGET = {
    "dense": {
        "kernel": jnp.array([[1.0, -2.0], [0.5, 3.0]]),
        "bias": jnp.array([1.0, -1.0]),
    },
    "out": jnp.array(2.0),
}
_SCALE = {
    "dense": {
        "kernel": jnp.array([[1.0, 4.0], [9.0, 2.0]]),
        "bias": jnp.array([0.5, 7.0]),
    },
    "out": jnp.array(3.0),
}


def _init_params(dtype=jnp.float32):
    return jax.tree.map(lambda t: jnp.zeros_like(t, dtype=dtype), _TARGET)


def _noisy_grad(params, key):
    """g(θ, ξ) of ½Σ s(θ − target − ξ)², ξ ~ N(0, 0.1²) per coordinate."""
    leaves, treedef = jax.tree.flatten(params)
    keys = jax.tree.unflatten(treedef, list(jax.random.split(key, len(leaves))))

    def leaf(p, t, s, k):
        xi = 0.1 * jax.random.normal(k, p.shape)
        return (s * (p.astype(jnp.float32) - t - xi)).astype(p.dtype)

    return jax.tree.map(leaf, params, _TARGET, _SCALE, keys)


def _step(opt, params, state, key):
    updates, state = opt.update(
        _noisy_grad(params, key),
        state,
        params,
        grads_at_anchor=_noisy_grad(state.anchor, key),
    )
    return optax.apply_updates(params, updates), state


def _run(opt, key, steps=300, dtype=jnp.float32):
    params = _init_params(dtype)
    state = opt.init(params)

    def body(carry, k):
        return _step(opt, *carry, k), None

    (params, state), _ = jax.lax.scan(
        body, (params, state), jax.random.split(key, steps)
    )
    return params, state


def _loss(params):
    return sum(
        jnp.sum(0.5 * s * (p.astype(jnp.float32) - t) ** 2)
        for p, t, s in zip(
            jax.tree.leaves(params),
            jax.tree.leaves(_TARGET),
            jax.tree.leaves(_SCALE),
            strict=True,
        )
    )


def _assert_same_avals(a, b):
    assert jax.tree.structure(a) == jax.tree.structure(b)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        x, y = jnp.asarray(x), jnp.asarray(y)
        assert (x.shape, x.dtype, x.weak_type) == (y.shape, y.dtype, y.weak_type)


# -- The battery ---------------------------------------------------------------


def test_jit_and_no_recompile_on_second_call():
    opt = fixed_point()
    traces = []

    @jax.jit
    def step(params, state, key):
        traces.append(None)
        return _step(opt, params, state, key)

    params = _init_params()
    state = opt.init(params)
    params, state = step(params, state, jax.random.key(0))
    with test_utils.log_compilations() as logs:
        params, state = step(params, state, jax.random.key(1))
    assert not logs, "fixed_point recompiles on the second call"
    assert len(traces) == 1


def test_accepts_unexpected_extra_args():
    opt = fixed_point()
    params = _init_params()
    state = opt.init(params)
    g = _noisy_grad(params, jax.random.key(0))
    opt.update(g, state, params, grads_at_anchor=g, some_other_signal=1)


@pytest.mark.parametrize("dtype", [jnp.bfloat16, jnp.float32])
def test_preserves_params_dtype(dtype):
    opt = fixed_point()
    params = _init_params(dtype)
    state = jax.jit(opt.init)(params)
    g = _noisy_grad(params, jax.random.key(0))
    updates, state = jax.jit(opt.update)(g, state, params, grads_at_anchor=g)
    for u in jax.tree.leaves(updates) + jax.tree.leaves(state.anchor):
        assert u.dtype == dtype
    params, state = jax.jit(lambda p, s: _run(opt, jax.random.key(0), 50, dtype))(
        params, state
    )
    assert all(p.dtype == dtype for p in jax.tree.leaves(params))
    assert all(jnp.all(jnp.isfinite(p)) for p in jax.tree.leaves(params))


@pytest.mark.parametrize("dtype", ["bfloat16", "float32", "float64"])
def test_state_shape_dtype_stable_inside_lax_cond(dtype):
    with jax.enable_x64(dtype == "float64"):
        dtype = jnp.dtype(dtype)
        opt = fixed_point()

        @jax.jit
        def step(params, state, key):
            # lax.cond defeats compiler shortcuts and demands identical avals.
            cond = jax.random.randint(key, (), 0, 2) == 0
            return jax.lax.cond(
                cond, lambda: _step(opt, params, state, key), lambda: (params, state)
            )

        params = _init_params(dtype)
        state = opt.init(params)
        for i in range(3):
            new_params, new_state = step(params, state, jax.random.key(i))
            _assert_same_avals(new_params, params)
            _assert_same_avals(new_state, state)
            params, state = new_params, new_state


def test_state_structure_unchanged_by_update_and_scalars_fixed():
    opt = fixed_point()
    params = _init_params()
    state = opt.init(params)
    assert isinstance(state, FixedPointState)
    new_params, new_state = jax.jit(lambda p, s: _step(opt, p, s, jax.random.key(0)))(
        params, state
    )
    _assert_same_avals(new_state, state)
    for name in FixedPointState._fields:
        value = getattr(state, name)
        if name in ("anchor", "grad_sum", "anchor_grad_sum"):
            continue
        expected = (
            jnp.int32
            if name in ("count", "num_periods", "num_halvings")
            else jnp.float32
        )
        assert value.shape == () and value.dtype == expected and not value.weak_type, (
            name
        )


def test_stable_and_learning_inside_lax_scan():
    params, state = jax.jit(lambda k: _run(fixed_point(), k, steps=3000))(
        jax.random.key(0)
    )
    assert all(bool(jnp.all(jnp.isfinite(x))) for x in jax.tree.leaves((params, state)))
    assert float(_loss(params)) < 1e-2 * float(_loss(_init_params()))
    assert int(state.num_halvings) >= 1 and float(state.step_size) < 2 / 9  # 2/λ_max


def test_update_has_no_control_flow_primitives():
    # The update must be straight-line selects (cheap under vmap on GPU).
    opt = fixed_point()
    params = _init_params()
    state = opt.init(params)
    g = _noisy_grad(params, jax.random.key(0))
    jaxpr = jax.make_jaxpr(lambda s: opt.update(g, s, params, grads_at_anchor=g))(state)
    prims = {eqn.primitive.name for eqn in jaxpr.jaxpr.eqns}
    assert not prims & {"cond", "while", "scan", "select_n_cond"}, prims


def test_same_under_inject_hyperparams():
    opt = fixed_point(alpha0=0.3, initial_step_size=0.5)
    opt_inject = optax.inject_hyperparams(
        fixed_point, static_args=("scaling", "hbar_floor", "increment")
    )(alpha0=0.3, initial_step_size=0.5)
    params = _init_params()
    s, s_inj = opt.init(params), opt_inject.init(params)
    for i in range(20):
        key = jax.random.key(i)
        g, gs = _noisy_grad(params, key), _noisy_grad(s.anchor, key)
        u, s = opt.update(g, s, params, grads_at_anchor=gs)
        u_inj, s_inj = opt_inject.update(g, s_inj, params, grads_at_anchor=gs)
        test_utils.assert_trees_all_close(u_inj, u, rtol=1e-6)
        params = optax.apply_updates(params, u)
    test_utils.assert_trees_all_close(s_inj.inner_state, s, rtol=1e-6)


# -- Semantics and equivalences ------------------------------------------------


def test_updates_reach_the_algorithms_next_point_whatever_params_were():
    opt = fixed_point()
    params = _init_params()
    state = opt.init(params)
    key = jax.random.key(0)
    for _ in range(5):
        params, state = _step(opt, params, state, key)
    # Perturb params (e.g. produced by another code path): the update still
    # lands on θ* − βG computed from the state.
    shifted = jax.tree.map(lambda p: p + 0.37, params)
    g = _noisy_grad(params, key)
    with pytest.warns(UserWarning, match="overwritten"):  # said outside jit
        updates, new_state = opt.update(
            g, state, shifted, grads_at_anchor=_noisy_grad(state.anchor, key)
        )
    test_utils.assert_trees_all_close(
        optax.apply_updates(shifted, updates), fixed_point_params(new_state), atol=1e-6
    )


def test_optax_path_equals_pure_path():
    hp = FixedPointHyperParams(alpha0=0.25, scaling="decay")
    opt = fixed_point(alpha0=0.25, scaling="decay")
    keys = jax.random.split(jax.random.key(3), 400)

    # Same inputs -> bitwise-identical states; params + updates == next point
    # up to the rounding of p + (x - p).
    def both_body(carry, key):
        state_opt, state_pure = carry
        params = fixed_point_params(state_pure)
        g, gs = _noisy_grad(params, key), _noisy_grad(state_pure.anchor, key)
        updates, state_opt = opt.update(g, state_opt, params, grads_at_anchor=gs)
        nxt, state_pure = fixed_point_step(state_pure, g, gs, hp)
        gap = jax.tree.map(
            lambda u, p, n: jnp.max(jnp.abs(p + u - n)), updates, params, nxt
        )
        return (state_opt, state_pure), gap

    params = _init_params()
    (s_opt, s_pure), gaps = jax.lax.scan(
        both_body, (opt.init(params), fixed_point_init(params, hp)), keys
    )
    test_utils.assert_trees_all_equal(s_opt, s_pure)
    assert max(float(jnp.max(x)) for x in jax.tree.leaves(gaps)) < 1e-6
    assert int(s_pure.num_periods) > 10

    # Whole trajectories, each path fed its own params, stay together.
    def optax_body(carry, key):
        params, state = _step(opt, *carry, key)
        return (params, state), params

    def pure_body(state, key):
        params = fixed_point_params(state)
        nxt, state = fixed_point_step(
            state, _noisy_grad(params, key), _noisy_grad(state.anchor, key), hp
        )
        return state, nxt

    (_, s_opt), traj_opt = jax.lax.scan(optax_body, (params, opt.init(params)), keys)
    s_pure, traj_pure = jax.lax.scan(pure_body, fixed_point_init(params, hp), keys)
    test_utils.assert_trees_all_close(traj_opt, traj_pure, rtol=1e-5, atol=1e-5)
    test_utils.assert_trees_all_close(s_opt, s_pure, rtol=1e-5, atol=1e-5)


def test_pure_path_next_params_equals_fixed_point_params_bitwise():
    hp = FixedPointHyperParams()
    state = fixed_point_init(_init_params(), hp)
    for i in range(60):
        key = jax.random.key(i)
        params = fixed_point_params(state)
        nxt, state = fixed_point_step(
            state, _noisy_grad(params, key), _noisy_grad(state.anchor, key), hp
        )
        test_utils.assert_trees_all_equal(nxt, fixed_point_params(state))


def _seed_run(seed):
    return _run(fixed_point(), jax.random.key(seed), steps=200)


def test_vmap_over_seeds_equals_python_loop():
    seeds = jnp.arange(4)
    batched = jax.jit(jax.vmap(_seed_run))(seeds)
    single = jax.jit(_seed_run)
    for i in range(4):
        one = single(seeds[i])
        test_utils.assert_trees_all_close(
            jax.tree.map(lambda x, i=i: x[i], batched), one, rtol=1e-5, atol=1e-6
        )


def test_same_seed_bit_identical_different_seeds_differ():
    run = jax.jit(_seed_run)
    a, b, c = run(0), run(0), run(1)
    test_utils.assert_trees_all_equal(a, b)
    assert not np.allclose(np.asarray(a[0]["out"]), np.asarray(c[0]["out"]))


def test_vmap_over_alpha0_equals_separate_runs():
    alphas = jnp.array([0.1, 0.2, 0.4], jnp.float32)
    key = jax.random.key(7)

    def run(alpha0):
        return _run(fixed_point(alpha0=alpha0), key, steps=300)

    batched = jax.jit(jax.vmap(run))(alphas)
    single = jax.jit(run)  # unbatched; alpha0 a traced scalar (one compile)
    for i in range(3):
        one = single(alphas[i])
        test_utils.assert_trees_all_close(
            jax.tree.map(lambda x, i=i: x[i], batched), one, rtol=1e-5, atol=1e-6
        )
    # The hyperparameter matters.
    assert len(set(np.asarray(batched[1].step_size).tolist())) == 3


def test_vmap_over_hyperparams_dataclass_in_pure_path():
    hps = FixedPointHyperParams(
        alpha0=jnp.array([0.1, 0.3]), initial_step_size=jnp.array([1.0, 0.5])
    )
    params = _init_params()

    def run(hp):
        state = fixed_point_init(params, hp)
        g = _noisy_grad(params, jax.random.key(0))
        return fixed_point_step(state, g, g, hp)[1].step_size

    # Map the array fields, broadcast the Python-number ones.
    in_axes = dataclasses.replace(
        jax.tree.map(lambda _: None, hps), alpha0=0, initial_step_size=0
    )
    betas = jax.vmap(run, in_axes=(in_axes,))(hps)
    np.testing.assert_allclose(np.asarray(betas), [1.0, 0.5])


def test_non_finite_gradient_halves_and_keeps_state_finite():
    opt = fixed_point(k0=0)
    params = _init_params()
    state = opt.init(params)
    for i in range(10):
        params, state = _step(opt, params, state, jax.random.key(i))
    halvings, beta = int(state.num_halvings), float(state.step_size)
    g = _noisy_grad(params, jax.random.key(99))
    bad = jax.tree.map(lambda x: jnp.full_like(x, jnp.nan), g)
    updates, state = opt.update(bad, state, params, grads_at_anchor=g)
    assert int(state.num_halvings) == halvings + 1
    assert float(state.step_size) == beta / 2
    params = optax.apply_updates(params, updates)
    test_utils.assert_trees_all_equal(params, state.anchor)
    assert all(bool(jnp.all(jnp.isfinite(x))) for x in jax.tree.leaves(state))


# -- Errors --------------------------------------------------------------------


@pytest.mark.parametrize(
    "kwargs, name",
    [
        ({"alpha0": 0.0}, "alpha0"),
        ({"alpha0": -1.0}, "alpha0"),
        ({"alpha1": 1.0}, "alpha1"),
        ({"alpha1": 0.0}, "alpha1"),
        ({"alpha2": 0.0}, "alpha2"),
        ({"alpha2": 1.5}, "alpha2"),
        ({"initial_step_size": 0.0}, "initial_step_size"),
        ({"n_min": 1}, "n_min"),
        ({"k0": -1}, "k0"),
        ({"kappa0": 0.0}, "kappa0"),
        ({"period_growth": 1.0}, "period_growth"),
        ({"scaling": "mean"}, "scaling"),
        ({"hbar_floor": "zero"}, "hbar_floor"),
        ({"increment": "add"}, "increment"),
    ],
)
def test_bad_hyperparameters_raise_value_error_naming_them(kwargs, name):
    with pytest.raises(ValueError, match=name):
        fixed_point(**kwargs)
    with pytest.raises(ValueError, match=name):
        fixed_point_init(_init_params(), FixedPointHyperParams(**kwargs))


def test_array_hyperparameters_are_not_validated_eagerly():
    fixed_point(alpha0=jnp.array(0.2), alpha1=jnp.array(0.9))


def test_missing_grads_at_anchor_is_a_clear_error():
    opt = fixed_point()
    params = _init_params()
    state = opt.init(params)
    g = _noisy_grad(params, jax.random.key(0))
    with pytest.raises(TypeError, match="grads_at_anchor"):
        opt.update(g, state, params)
    with pytest.raises(TypeError, match="grads_at_anchor"):
        opt.update(g, state, params, grads_at_anchor=None)
    with pytest.raises(ValueError, match="params"):
        opt.update(g, state, None, grads_at_anchor=g)


def test_docstring_examples():
    # `acerjax.optim.fixed_point` is the function; the module is in sys.modules.
    fp_module = importlib.import_module("acerjax.optim.fixed_point")
    result = doctest.testmod(fp_module, optionflags=doctest.ELLIPSIS)
    assert result.attempted > 0 and result.failed == 0
