"""The paper's two-layer perceptrons for actor and critic (one factory for both).

Section 6.1.2: "2-layer perceptrons with sigmoidal neurons in their hidden
layers and linear neurons in their output layers … All neurons in the networks
have a constant input (bias). The initial weights in the hidden layers are
drawn randomly from the normal distribution N(0, 1) and weights of the output
layers are initially set to zero." The bias is the weight of the constant
input, so hidden biases are N(0, 1) too and output biases 0.

"Sigmoidal" is not pinned down further; we default to tanh (zero-centred, the
usual choice in the author's later code) and offer the logistic function as
the ``"logistic"`` option.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree
from jax.typing import ArrayLike

ACTIVATIONS = {"tanh": jnp.tanh, "logistic": jax.nn.sigmoid}


class MLP(nn.Module):
    """x ↦ W₂ σ(W₁ x + b₁) + b₂ with W₁, b₁ ~ N(0, 1) and W₂ = b₂ = 0 at init.

    Attributes:
      hidden: hidden units.
      out: outputs.
      activation: ``"tanh"`` or ``"logistic"``.
    """

    hidden: int
    out: int
    activation: str = "tanh"

    @nn.compact
    def __call__(self, x: ArrayLike) -> jax.Array:
        """``[..., in] -> [..., out]``."""
        normal, zeros = nn.initializers.normal(stddev=1.0), nn.initializers.zeros
        # Full float32 dots: a GPU would use TF32 by default, 10 mantissa
        # bits, and the fixed point's decisions then flip by rounding.
        dense = functools.partial(nn.Dense, precision=jax.lax.Precision.HIGHEST)
        h = dense(self.hidden, kernel_init=normal, bias_init=normal, name="hidden")(x)
        h = ACTIVATIONS[self.activation](h)
        return dense(self.out, kernel_init=zeros, bias_init=zeros, name="output")(h)


def make_mlp(hidden: int, out: int, activation: str = "tanh") -> MLP:
    """The one perceptron factory used by actor and critic (``hidden`` = N_A or N_C).

    Example:
      >>> net = make_mlp(4, 2)
      >>> params = net.init(jax.random.key(0), jnp.zeros(3))
      >>> net.apply(params, jnp.ones(3)).tolist()  # zero output layer at init
      [0.0, 0.0]

    References:
      Wawrzyński & Tanwani (2013), Sections 6.1.2 and 6.2.2.
    """
    if activation not in ACTIVATIONS:
        raise ValueError(
            f"activation must be one of {tuple(ACTIVATIONS)}: {activation}"
        )
    return MLP(hidden=hidden, out=out, activation=activation)


@dataclasses.dataclass(frozen=True)
class AcerNetworks:
    """Actor μ(s; θ) ``[O] -> [A]`` and critic V̄(s; ν) ``[O] -> []``.

    Each network's parameters are one vector ``[P]``
    (``jax.flatten_util.ravel_pytree`` of the flax tree): the gradient
    estimates and the fixed-point states are then vectors ``[P]`` too, and
    every whole-state operation (the fixed-point module's reductions, the
    fault-isolation and masking selects, stacking θ with θ*) is one array
    operation instead of one per leaf. ``actor_tree`` / ``critic_tree`` give
    back the flax trees.
    """

    actor: MLP
    critic: MLP
    observation_size: int

    def _trees(self, key: jax.Array) -> tuple[Any, Any]:
        key_actor, key_critic = jax.random.split(key)
        dummy = jnp.zeros((self.observation_size,), jnp.float32)
        return self.actor.init(key_actor, dummy), self.critic.init(key_critic, dummy)

    @functools.cached_property
    def _unravel(self) -> tuple[Any, Any]:
        shapes = jax.eval_shape(self._trees, jax.random.key(0))
        zeros = jax.tree.map(lambda s: np.zeros(s.shape, s.dtype), shapes)
        return tuple(ravel_pytree(tree)[1] for tree in zeros)

    def init(self, key: jax.Array) -> tuple[jax.Array, jax.Array]:
        """``(θ [P_A], ν [P_C])`` from one key (one split per network)."""
        actor, critic = self._trees(key)
        return ravel_pytree(actor)[0], ravel_pytree(critic)[0]

    def actor_tree(self, params: jax.Array) -> Any:
        """θ ``[P_A]`` as the flax parameter tree."""
        return self._unravel[0](params)

    def critic_tree(self, params: jax.Array) -> Any:
        """ν ``[P_C]`` as the flax parameter tree."""
        return self._unravel[1](params)

    def actor_apply(self, params: jax.Array, obs: ArrayLike) -> jax.Array:
        """μ(s; θ): ``[..., O] -> [..., A]``."""
        return self.actor.apply(self.actor_tree(params), obs)

    def critic_apply(self, params: jax.Array, obs: ArrayLike) -> jax.Array:
        """V̄(s; ν): ``[..., O] -> [...]``."""
        return self.critic.apply(self.critic_tree(params), obs)[..., 0]


def make_acer_networks(
    observation_size: int,
    action_size: int,
    *,
    actor_hidden: int,
    critic_hidden: int,
    activation: str = "tanh",
) -> AcerNetworks:
    """Actor ``[O] -> [A]`` (N_A hidden units) and critic ``[O] -> []`` (N_C).

    ``action_size`` A is the actor's outputs: actions (softmax) or action
    dimensions (Gaussian).

    Example:
      >>> nets = make_acer_networks(3, 2, actor_hidden=4, critic_hidden=5)
      >>> actor_params, critic_params = nets.init(jax.random.key(0))
      >>> nets.critic_apply(critic_params, jnp.ones((7, 3))).shape
      (7,)

    References:
      Wawrzyński & Tanwani (2013), Sections 6.1.2 and 6.2.2.
    """
    return AcerNetworks(
        actor=make_mlp(actor_hidden, action_size, activation),
        critic=make_mlp(critic_hidden, 1, activation),
        observation_size=observation_size,
    )
