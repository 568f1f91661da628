"""The helpers that give fixed_point its two gradients (acerjax.optim.anchor)."""

import jax
import jax.numpy as jnp
import optax
import pytest
from optax._src import test_utils

from acerjax.optim import (
    FixedPointState,
    anchor_params,
    chain_at_anchor,
    fixed_point,
    fixed_point_params,
    fixed_point_states,
    value_and_grads_at_anchor,
)

# The paper's split: one fixed-point module per parameter group.
_PARAMS = {
    "actor": {"w": jnp.array([0.5, -1.0, 2.0]), "b": jnp.array(0.1, jnp.float32)},
    "critic": {"w": jnp.array([[1.0, 0.0], [0.5, -0.5]])},
}
_LABELS = {"actor": "actor", "critic": "critic"}


def _loss(params, x):
    """A coupled loss (the actor's term reads the critic), scalar."""
    a, c = params["actor"], params["critic"]
    value = jnp.tanh(c["w"] @ x[:2]).sum()
    return 0.5 * jnp.sum((a["w"] * x - value) ** 2) + a["b"] ** 2 + value**2


def _samples(n, seed=0):
    return jax.random.normal(jax.random.key(seed), (n, 3))


def _step(opt, params, state, x, vmap=False):
    _, g, g_anchor = value_and_grads_at_anchor(_loss, params, state, x, vmap=vmap)
    updates, state = opt.update(g, state, params, grads_at_anchor=g_anchor)
    return optax.apply_updates(params, updates), state


def _train(opt, steps=30, vmap=False, params=_PARAMS):
    def body(carry, x):
        return _step(opt, *carry, x, vmap=vmap), None

    (params, state), _ = jax.lax.scan(body, (params, opt.init(params)), _samples(steps))
    return params, state


_INJECTED = optax.inject_hyperparams(
    fixed_point, static_args=("scaling", "hbar_floor", "increment")
)
_OPTIMIZERS = {
    "alone": lambda: fixed_point(),
    "chain": lambda: optax.chain(optax.scale(1.0), fixed_point()),
    "inject_hyperparams": lambda: _INJECTED(alpha0=0.3),
    "multi_transform": lambda: optax.multi_transform(
        {"actor": fixed_point(0.2), "critic": fixed_point(0.3)}, _LABELS
    ),
    "multi_transform_with_adam": lambda: optax.multi_transform(
        {"actor": fixed_point(0.2), "critic": optax.adam(1e-2)}, _LABELS
    ),
}


def _manual_anchor(name, state, params):
    """Where each optimizer keeps θ*, written out by hand."""
    if name == "alone":
        return state.anchor
    if name == "chain":
        return state[1].anchor
    if name == "inject_hyperparams":
        return state.inner_state.anchor
    actor = state.inner_states["actor"].inner_state.anchor["actor"]
    if name == "multi_transform":
        critic = state.inner_states["critic"].inner_state.anchor["critic"]
    else:  # Adam has no anchor: the critic's current point
        critic = params["critic"]
    return {"actor": actor, "critic": critic}


@pytest.mark.parametrize("name", sorted(_OPTIMIZERS))
def test_anchor_found_in_every_wrapper_and_grads_match_direct_ones(name):
    opt = _OPTIMIZERS[name]()
    params, state = jax.jit(lambda: _train(opt, steps=25))()
    step = jax.jit(lambda p, s, x: _step(opt, p, s, x))
    for x in _samples(20, seed=1):  # to the middle of a period, where θ ≠ θ*
        if all(int(s.count) > 0 for _, s in fixed_point_states(state)):
            break
        params, state = step(params, state, x)
    anchor = _manual_anchor(name, state, params)
    assert not jnp.allclose(anchor["actor"]["w"], params["actor"]["w"])
    test_utils.assert_trees_all_equal(anchor_params(state, params), anchor)
    x = _samples(1, seed=5)[0]
    for vmap in (False, True):
        loss, g, g_anchor = value_and_grads_at_anchor(
            _loss, params, state, x, vmap=vmap
        )
        test_utils.assert_trees_all_close(loss, _loss(params, x), rtol=1e-6)
        test_utils.assert_trees_all_close(g, jax.grad(_loss)(params, x), rtol=1e-5)
        test_utils.assert_trees_all_close(
            g_anchor, jax.grad(_loss)(anchor, x), rtol=1e-5
        )


def test_fixed_point_states_lists_each_group_with_its_path():
    opt = _OPTIMIZERS["multi_transform"]()
    found = fixed_point_states(opt.init(_PARAMS))
    assert [path for path, _ in found] == [
        "PartitionState.inner_states['actor']MaskedState.inner_state",
        "PartitionState.inner_states['critic']MaskedState.inner_state",
    ]
    assert all(isinstance(s, FixedPointState) for _, s in found)


def test_vmapped_pair_trains_like_two_calls():
    opt = _OPTIMIZERS["multi_transform"]()
    two = jax.jit(lambda: _train(opt, steps=40, vmap=False))()
    one = jax.jit(lambda: _train(opt, steps=40, vmap=True))()
    # Same math; a batched matmul may round differently.
    test_utils.assert_trees_all_close(one, two, rtol=1e-4, atol=1e-6)
    assert int(two[1].inner_states["actor"].inner_state.num_periods) >= 1


def test_has_aux_returns_the_aux_at_params():
    opt = fixed_point()
    state = opt.init(_PARAMS)
    x = _samples(1)[0]
    (loss, aux), g, _ = value_and_grads_at_anchor(
        lambda p, x: (_loss(p, x), p["actor"]["b"] * 2),
        _PARAMS,
        state,
        x,
        has_aux=True,
    )
    assert float(aux) == pytest.approx(0.2) and float(loss) > 0
    test_utils.assert_trees_all_close(g, jax.grad(_loss)(_PARAMS, x))


def test_jitted_step_compiles_once():
    opt = _OPTIMIZERS["multi_transform"]()
    traces = []

    @jax.jit
    def step(params, state, x):
        traces.append(None)
        return _step(opt, params, state, x)

    params, state = _PARAMS, opt.init(_PARAMS)
    first, *rest = list(_samples(3))  # slicing compiles too: do it outside
    params, state = step(params, state, first)
    with test_utils.log_compilations() as logs:
        for x in rest:
            params, state = step(params, state, x)
    assert not logs and len(traces) == 1


@pytest.mark.parametrize("vmap", [False, True])
def test_dtypes_preserved_through_the_pair(vmap):
    params = {"w": jnp.ones(3, jnp.bfloat16), "b": jnp.zeros((), jnp.float32)}
    opt = optax.chain(optax.scale(1.0), fixed_point())
    state = opt.init(params)
    loss = lambda p, x: jnp.sum((p["w"].astype(jnp.float32) - x) ** 2) + p["b"] ** 2
    x = jnp.arange(3.0)
    _, g, g_anchor = value_and_grads_at_anchor(loss, params, state, x, vmap=vmap)
    for tree in (g, g_anchor):
        assert tree["w"].dtype == jnp.bfloat16 and tree["b"].dtype == jnp.float32
    updates, state = opt.update(g, state, params, grads_at_anchor=g_anchor)
    assert updates["w"].dtype == jnp.bfloat16


def test_no_fixed_point_state_is_a_clear_error():
    with pytest.raises(ValueError, match="holds no FixedPointState"):
        anchor_params(optax.adam(1e-3).init(_PARAMS), _PARAMS)


def test_anchor_not_matching_params_names_both_trees():
    state = fixed_point().init(_PARAMS)
    with pytest.raises(ValueError, match=r"anchor: .*\n  params: ") as info:
        anchor_params(state, _PARAMS["actor"])
    assert "critic" in str(info.value)  # the anchor's tree is printed
    wrong_shape = {**_PARAMS, "critic": {"w": jnp.zeros((3, 2))}}
    with pytest.raises(ValueError, match=r"\(3, 2\)"):
        anchor_params(state, wrong_shape)


def test_two_fixed_points_on_one_parameter_is_an_error():
    state = optax.chain(fixed_point(), fixed_point()).init(_PARAMS)
    with pytest.raises(ValueError, match=r"two fixed-point states .*\[0\].*\[1\]"):
        anchor_params(state, _PARAMS)


# -- chain_at_anchor --------------------------------------------------------------


def _clip_run(opt, steps=60):
    """Steep quadratic: ‖g‖ ≫ 1 throughout, so the clip is always active."""
    loss = lambda p, x: 50.0 * jnp.sum((p - 3.0 - 0.1 * x) ** 2)
    params = jnp.zeros(3)
    state = opt.init(params)

    def step(carry, x):
        params, state = carry
        _, g, g_anchor = value_and_grads_at_anchor(loss, params, state, x)
        updates, state = opt.update(g, state, params, grads_at_anchor=g_anchor)
        return (optax.apply_updates(params, updates), state), None

    return jax.lax.scan(step, (params, state), _samples(steps))[0]


# Hand-picked g ≠ g* at θ = θ*, which fixed_point.update warns about.
@pytest.mark.filterwarnings("ignore:fixed_point.update")
def test_chain_at_anchor_clips_both_gradients_alike():
    clip = optax.clip_by_global_norm(1.0)
    opt = chain_at_anchor(clip, fixed_point())
    params = jnp.zeros(3)
    state = opt.init(params)
    assert len(state) == 2 and isinstance(state[1], FixedPointState)
    g, g_anchor = jnp.array([3.0, 0.0, 4.0]), jnp.array([0.5, 0.0, 0.7])
    updates, state = opt.update(g, state, params, grads_at_anchor=g_anchor)
    # Hand-computed: g / ‖g‖ = g / 5; ‖g*‖ < 1 is kept. They are close, so the
    # step is stable and the sums hold them.
    test_utils.assert_trees_all_close(state[1].grad_sum, g / 5)
    test_utils.assert_trees_all_close(state[1].anchor_grad_sum, g_anchor)
    # The same as fixed_point fed both clipped gradients.
    ref = fixed_point()
    ref_updates, ref_state = ref.update(
        g / 5, ref.init(params), params, grads_at_anchor=g_anchor
    )
    test_utils.assert_trees_all_equal((updates, state[1]), (ref_updates, ref_state))


def test_plain_chain_misleads_the_fixed_point_chain_at_anchor_does_not():
    clip = optax.clip_by_global_norm(1.0)
    _, plain = jax.jit(lambda: _clip_run(optax.chain(clip, fixed_point())))()
    params, fair = jax.jit(lambda: _clip_run(chain_at_anchor(clip, fixed_point())))()
    # optax.chain clips g but not g*: their sums disagree and β is halved over
    # and over; clipped alike, β settles and θ moves towards 3.
    assert int(plain[1].num_halvings) >= int(fair[1].num_halvings) + 5
    assert float(plain[1].step_size) < 1e-2 * float(fair[1].step_size)
    assert float(jnp.max(jnp.abs(params - 3.0))) < 2.9


def test_chain_at_anchor_errors():
    with pytest.raises(ValueError, match="transform 0 has a state with arrays"):
        chain_at_anchor(optax.scale_by_adam(), fixed_point()).init(jnp.zeros(2))
    opt = chain_at_anchor(optax.clip(1.0), fixed_point())
    state = opt.init(jnp.zeros(2))
    with pytest.raises(TypeError, match="grads_at_anchor"):
        opt.update(jnp.ones(2), state, jnp.zeros(2))
    with pytest.raises(ValueError, match="at least one"):
        chain_at_anchor()


# -- chain_at_anchor with transforms that read params ----------------------------

_THETA_STAR = {"w": jnp.array([[0.5, -1.0], [2.0, 0.3]]), "b": jnp.array([-0.2, 0.4])}
_G_SUM = {"w": jnp.array([[1.0, 2.0], [-1.0, 0.5]]), "b": jnp.array([0.3, -0.1])}
_WD_MASK = {"w": True, "b": False}

# Every stateless optax transform that reads params (the ones chain_at_anchor
# accepts before the fixed point), with a mask as a tree and as a callable.
_PARAM_READERS = {
    "add_decayed_weights": lambda: optax.add_decayed_weights(0.1),
    "add_decayed_weights(mask=tree)": lambda: optax.add_decayed_weights(
        0.1, mask=_WD_MASK
    ),
    "add_decayed_weights(mask=fn)": lambda: optax.add_decayed_weights(
        0.1, mask=lambda p: jax.tree.map(lambda x: x.ndim > 1, p)
    ),
    "masked(add_decayed_weights)": lambda: optax.masked(
        optax.add_decayed_weights(0.1), _WD_MASK
    ),
    "keep_params_nonnegative": optax.keep_params_nonnegative,
    "scale_by_trust_ratio": optax.scale_by_trust_ratio,
    "scale_by_param_block_norm": optax.scale_by_param_block_norm,
    "scale_by_param_block_rms": optax.scale_by_param_block_rms,
}


@pytest.mark.parametrize("name", sorted(_PARAM_READERS))
def test_chain_at_anchor_hands_the_anchor_to_transforms_that_read_params(name):
    make = _PARAM_READERS[name]
    opt = chain_at_anchor(make(), fixed_point())
    # A state in mid-period: anchor θ*, β = 0.25, one sample summed, so the
    # current point θ = θ* − βG differs from θ*.
    state = opt.init(_THETA_STAR)
    fp = state[-1]._replace(
        grad_sum=_G_SUM, step_size=jnp.float32(0.25), count=jnp.int32(1)
    )
    state = (*state[:-1], fp)
    theta = fixed_point_params(fp)
    g = {"w": jnp.array([[0.1, -0.2], [0.3, 0.4]]), "b": jnp.array([0.5, 0.6])}
    g_star = jax.tree.map(lambda x: 0.9 * x + 0.05, g)
    updates, new_state = opt.update(g, state, theta, grads_at_anchor=g_star)
    # Reference: the transform applied by hand at θ to g and at θ* to g*.
    t = make()
    ref_g, _ = t.update(g, t.init(theta), theta)
    ref_g_star, _ = t.update(g_star, t.init(theta), _THETA_STAR)
    ref_updates, ref_fp = fixed_point().update(
        ref_g, fp, theta, grads_at_anchor=ref_g_star
    )
    test_utils.assert_trees_all_close((updates, new_state[-1]), (ref_updates, ref_fp))
    # The anchor side saw θ*, not θ: the two references differ.
    ref_at_theta, _ = t.update(g_star, t.init(theta), theta)
    assert not all(
        jax.tree.leaves(jax.tree.map(jnp.allclose, ref_at_theta, ref_g_star))
    )


def test_weight_decay_before_the_fixed_point_is_the_l2_term_in_the_loss():
    # chain_at_anchor(add_decayed_weights(λ), fp) on ℓ equals fp on
    # ℓ + ½λ‖θ‖² (the gradient of ½λ‖θ‖² is λθ, at θ and at θ* alike).
    lam = 0.05
    l2 = lambda p, x: (
        _loss(p, x) + 0.5 * lam * sum(jnp.sum(leaf**2) for leaf in jax.tree.leaves(p))
    )

    def run(opt, loss):
        def body(carry, x):
            params, state = carry
            _, g, g_anchor = value_and_grads_at_anchor(loss, params, state, x)
            updates, state = opt.update(g, state, params, grads_at_anchor=g_anchor)
            return (optax.apply_updates(params, updates), state), None

        init = (_PARAMS, opt.init(_PARAMS))
        return jax.lax.scan(body, init, _samples(40))[0]

    decayed = chain_at_anchor(optax.add_decayed_weights(lam), fixed_point(k0=0))
    params, state = jax.jit(lambda: run(decayed, _loss))()
    ref_params, ref_state = jax.jit(lambda: run(fixed_point(k0=0), l2))()
    assert int(ref_state.num_periods) >= 2  # the anchor has moved off θ₀
    # The two sum λθ and g in another order: equal up to float32 rounding.
    test_utils.assert_trees_all_close(params, ref_params, rtol=1e-3, atol=1e-5)
    test_utils.assert_trees_all_close(state[-1], ref_state, rtol=1e-3, atol=1e-5)


def test_chain_at_anchor_with_weight_decay_as_in_the_issue_runs_eagerly():
    opt = chain_at_anchor(optax.add_decayed_weights(1e-4), fixed_point())
    params, state = _PARAMS, opt.init(_PARAMS)
    for x in _samples(5):
        params, state = _step(opt, params, state, x)
    assert all(jnp.all(jnp.isfinite(leaf)) for leaf in jax.tree.leaves(params))
    assert isinstance(state[-1], FixedPointState) and int(state[-1].count) > 0


def test_chain_at_anchor_needs_params():
    opt = chain_at_anchor(optax.add_decayed_weights(1e-4), fixed_point())
    state = opt.init(jnp.zeros(2))
    with pytest.raises(ValueError, match="needs params"):
        opt.update(jnp.ones(2), state, None, grads_at_anchor=jnp.ones(2))
