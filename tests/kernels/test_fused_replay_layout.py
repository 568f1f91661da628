"""The kernel's padded layout round-trips an AgentState bit for bit."""

import jax
import jax.numpy as jnp
import numpy as np

from acerjax.acer import (
    AcerHParams,
    agent_init,
    canonicalize_hparams,
    make_acer_networks,
    make_policy,
)
from acerjax.envs.base import DiscreteActions
from acerjax.kernels.replay_layout import make_spec, pack_agent, unpack_agent


def test_pack_then_unpack_is_the_identity():
    policy = make_policy(DiscreteActions(3))
    nets = make_acer_networks(5, 3, actor_hidden=6, critic_hidden=9)
    hp = canonicalize_hparams(AcerHParams())
    agent = agent_init(nets, jax.random.key(0), hp)
    # Distinct values in every leaf, so a swapped or transposed slot shows.
    leaves, treedef = jax.tree.flatten(agent)
    keys = jax.random.split(jax.random.key(1), len(leaves))
    leaves = [
        x + jax.random.normal(k, x.shape).astype(x.dtype)
        if jnp.issubdtype(x.dtype, jnp.floating)
        else x + 3
        for x, k in zip(leaves, keys, strict=True)
    ]
    agent = jax.tree.unflatten(treedef, leaves)
    spec = make_spec(nets, policy, k_max=4, capacity=8, num_steps=2)
    fused = jax.jit(lambda a: pack_agent(spec, nets, a))(agent)
    # Padded to powers of two: [4 points, 8, 8] for the actor's W₁ (5 × 6).
    assert fused.actor.w1.shape == (4, 8, 8) and fused.critic.w2.shape == (4, 1, 16)
    # The padding is exact zeros (the kernel keeps it so).
    assert float(jnp.abs(fused.actor.w1[:, 5:, :]).sum()) == 0.0
    assert float(jnp.abs(fused.critic.b1[:, :, 9:]).sum()) == 0.0
    back = jax.jit(lambda f, a: unpack_agent(nets, f, a))(fused, agent)
    assert jax.tree.structure(back) == jax.tree.structure(agent)
    for a, b in zip(jax.tree.leaves(back), jax.tree.leaves(agent), strict=True):
        assert a.dtype == b.dtype
        np.testing.assert_array_equal(a, b)
