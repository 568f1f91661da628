"""nnx_value_and_grads_at_anchor with flax nnx models and nnx.Optimizer."""

import jax
import jax.numpy as jnp
import optax
import pytest
from flax import nnx
from optax._src import test_utils

from acerjax.optim import (
    anchor_params,
    chain_at_anchor,
    fixed_point,
    nnx_value_and_grads_at_anchor,
)


class _Net(nnx.Module):
    """Dropout and batch statistics: state besides the parameters."""

    def __init__(self, rngs: nnx.Rngs):
        self.hidden = nnx.Linear(3, 8, rngs=rngs)
        self.norm = nnx.BatchNorm(8, rngs=rngs)
        self.drop = nnx.Dropout(0.3, rngs=rngs)
        self.out = nnx.Linear(8, 1, rngs=rngs)

    def __call__(self, x):
        return self.out(self.drop(jnp.tanh(self.norm(self.hidden(x)))))


def _loss(model, x, y):
    return jnp.mean((model(x) - y) ** 2)


def _batch(i):
    x = jax.random.normal(jax.random.key(i), (16, 3))
    return x, jnp.sin(x[:, :1]) + x[:, 1:2]


def _setup():
    model = _Net(nnx.Rngs(0))
    tx = chain_at_anchor(optax.clip_by_global_norm(10.0), fixed_point())
    return model, nnx.Optimizer(model, tx, wrt=nnx.Param)


@nnx.jit(static_argnames="vmap")
def _train_step(model, optimizer, x, y, vmap=False):
    loss, g, g_anchor = nnx_value_and_grads_at_anchor(
        _loss, model, optimizer, x, y, vmap=vmap
    )
    optimizer.update(model, g, grads_at_anchor=g_anchor)
    return loss


def _mid_period():
    """A model and optimizer whose anchor differs from the parameters."""
    model, optimizer = _setup()
    for i in range(40):
        _train_step(model, optimizer, *_batch(i))
        if i >= 10 and int(optimizer.opt_state[1].count[...]) > 0:
            return model, optimizer
    raise AssertionError("no step in the middle of a period")


@pytest.mark.parametrize("vmap", [False, True])
def test_grads_equal_nnx_grad_at_params_and_at_anchor(vmap):
    model, optimizer = _mid_period()
    params = nnx.state(model, nnx.Param)
    anchor = anchor_params(nnx.as_pure(optimizer.opt_state), nnx.as_pure(params))
    at_theta, at_anchor = nnx.clone(model), nnx.clone(model)
    nnx.update(at_anchor, anchor)
    assert not jnp.allclose(at_anchor.out.kernel[...], model.out.kernel[...])
    x, y = _batch(100)

    loss, g, g_anchor = nnx_value_and_grads_at_anchor(
        _loss, model, optimizer, x, y, vmap=vmap
    )
    # References: nnx.grad on copies in the same state (same dropout keys).
    ref_loss, ref_g = nnx.value_and_grad(_loss)(at_theta, x, y)
    ref_g_anchor = nnx.grad(_loss)(at_anchor, x, y)
    test_utils.assert_trees_all_close(loss, ref_loss, rtol=1e-5)
    assert jax.tree.structure(g) == jax.tree.structure(ref_g)
    test_utils.assert_trees_all_close(g, ref_g, rtol=1e-4, atol=1e-6)
    test_utils.assert_trees_all_close(g_anchor, ref_g_anchor, rtol=1e-4, atol=1e-6)
    # The side effects at θ (batch statistics, dropout's RNG count) reach the
    # model, as nnx.value_and_grad's do.
    test_utils.assert_trees_all_close(
        nnx.state(model, nnx.BatchStat), nnx.state(at_theta, nnx.BatchStat), rtol=1e-6
    )
    assert int(model.drop.rngs.count[...]) == int(at_theta.drop.rngs.count[...])


def test_training_compiles_once_and_learns():
    model, optimizer = _setup()
    x_test, y_test = _batch(999)
    model.eval()
    before = float(_loss(model, x_test, y_test))
    model.train()
    _train_step(model, optimizer, *_batch(0))
    batches = [_batch(i) for i in range(1, 150)]
    with test_utils.log_compilations() as logs:
        for x, y in batches:
            _train_step(model, optimizer, x, y)
    assert not logs
    model.eval()
    after = float(_loss(model, x_test, y_test))
    fp = optimizer.opt_state[1]
    assert 0 < float(fp.step_size[...]) < 1 and int(fp.num_periods[...]) > 3
    assert after < 0.5 * before


def test_has_aux():
    model, optimizer = _setup()
    (loss, aux), _, _ = nnx_value_and_grads_at_anchor(
        lambda m, x, y: (_loss(m, x, y), {"mean": m(x).mean()}),
        model,
        optimizer,
        *_batch(0),
        has_aux=True,
    )
    assert loss.shape == () and aux["mean"].shape == ()
