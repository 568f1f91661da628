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

import flax.linen as nn
import jax
import jax.numpy as jnp
from jax.typing import ArrayLike

_ACTIVATIONS = {"tanh": jnp.tanh, "logistic": jax.nn.sigmoid}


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
        normal = nn.initializers.normal(stddev=1.0)
        h = nn.Dense(self.hidden, kernel_init=normal, bias_init=normal, name="hidden")(
            x
        )
        h = _ACTIVATIONS[self.activation](h)
        zeros = nn.initializers.zeros
        return nn.Dense(self.out, kernel_init=zeros, bias_init=zeros, name="output")(h)


def make_mlp(hidden: int, out: int, activation: str = "tanh") -> MLP:
    """The one perceptron factory used by actor and critic.

    Args:
      hidden: hidden units (N_A or N_C).
      out: outputs (actions for the actor, 1 for the critic).
      activation: ``"tanh"`` or ``"logistic"``.

    Returns:
      An :class:`MLP` module.

    Example:
      >>> net = make_mlp(4, 2)
      >>> params = net.init(jax.random.key(0), jnp.zeros(3))
      >>> net.apply(params, jnp.ones(3)).tolist()  # zero output layer at init
      [0.0, 0.0]

    References:
      Wawrzyński & Tanwani (2013), Sections 6.1.2 and 6.2.2.
    """
    if activation not in _ACTIVATIONS:
        raise ValueError(
            f"activation must be one of {tuple(_ACTIVATIONS)}: {activation}"
        )
    return MLP(hidden=hidden, out=out, activation=activation)


@dataclasses.dataclass(frozen=True)
class AcerNetworks:
    """Actor μ(s; θ) ``[O] -> [A]`` and critic V̄(s; ν) ``[O] -> []``."""

    actor: MLP
    critic: MLP
    observation_size: int

    def init(self, key: jax.Array) -> tuple[dict, dict]:
        """``(actor_params, critic_params)`` from one key (one split per network)."""
        key_actor, key_critic = jax.random.split(key)
        dummy = jnp.zeros((self.observation_size,), jnp.float32)
        return self.actor.init(key_actor, dummy), self.critic.init(key_critic, dummy)

    def actor_apply(self, params: dict, obs: ArrayLike) -> jax.Array:
        """μ(s; θ): ``[..., O] -> [..., A]``."""
        return self.actor.apply(params, obs)

    def critic_apply(self, params: dict, obs: ArrayLike) -> jax.Array:
        """V̄(s; ν): ``[..., O] -> [...]``."""
        return self.critic.apply(params, obs)[..., 0]


def make_acer_networks(
    observation_size: int,
    action_size: int,
    *,
    actor_hidden: int,
    critic_hidden: int,
    activation: str = "tanh",
) -> AcerNetworks:
    """Actor and critic perceptrons from the one :func:`make_mlp` factory.

    Args:
      observation_size: O.
      action_size: A, outputs of the actor (actions or action dimensions).
      actor_hidden: N_A.
      critic_hidden: N_C.
      activation: ``"tanh"`` or ``"logistic"``.

    Returns:
      :class:`AcerNetworks`.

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
