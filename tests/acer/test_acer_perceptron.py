"""The explicit two-layer perceptron against flax's forward and jax.vjp."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from acerjax.acer import make_acer_networks
from acerjax.acer.networks import FlatLayout
from acerjax.acer.perceptron import FlatPerceptron


def _case(activation, out):
    nets = make_acer_networks(
        5, out, actor_hidden=7, critic_hidden=4, activation=activation, flat_params=True
    )
    actor, _ = nets.init(jax.random.key(0))
    # Two points (θ, θ*) with non-zero output layers.
    noise = jax.random.normal(jax.random.key(1), (2, actor.shape[0]))
    points = actor[None] + 0.5 * noise
    x = jax.random.normal(jax.random.key(2), (9, 5))
    return nets, points, x


@pytest.mark.parametrize("contraction", ["dot", "reduce"])
@pytest.mark.parametrize("activation", ["tanh", "logistic"])
def test_forward_and_backward_match_flax_and_vjp(activation, contraction):
    nets, points, x = _case(activation, out=3)
    actor_net, _ = nets.perceptrons(contraction)
    hidden, out = jax.jit(actor_net.forward)(points, x)
    assert hidden.shape == (2, 9, 7) and out.shape == (2, 9, 3)
    want = jax.vmap(nets.actor_apply, in_axes=(0, None))(points, x)
    np.testing.assert_allclose(out, want, rtol=1e-5, atol=1e-6)

    d_out = jax.random.normal(jax.random.key(3), (2, 3))
    grads = jax.jit(actor_net.backward)(points, x[0], hidden[:, 0], d_out)
    _, vjp = jax.vjp(jax.vmap(lambda p: nets.actor_apply(p, x[0])), points)
    (want,) = vjp(d_out)
    assert grads.shape == points.shape
    np.testing.assert_allclose(grads, want, rtol=1e-5, atol=1e-6)


def test_layout_slices_cover_the_vector_once():
    nets, points, _ = _case("tanh", out=3)
    actor_net, critic_net = nets.perceptrons()
    for net, size in ((actor_net, points.shape[1]), (critic_net, None)):
        spans = sorted(
            (start, start + int(np.prod(shape))) for _, start, shape in net.slices
        )
        assert spans[0][0] == 0
        assert all(a[1] == b[0] for a, b in zip(spans, spans[1:], strict=False))
        if size is not None:
            assert spans[-1][1] == size == net.size


def test_bad_inputs_are_refused():
    nets = make_acer_networks(2, 2, actor_hidden=3, critic_hidden=3)
    with pytest.raises(ValueError, match="flat_params"):
        nets.perceptrons()
    flat = make_acer_networks(2, 2, actor_hidden=3, critic_hidden=3, flat_params=True)
    with pytest.raises(ValueError, match="contraction"):
        flat.perceptrons("matmul")
    with pytest.raises(ValueError, match="two-layer"):
        FlatPerceptron.from_layout(FlatLayout.of({"w": jnp.zeros((2, 3))}), "tanh")
