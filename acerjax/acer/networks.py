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
import math
from typing import Any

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
class FlatLayout:
    """Where each leaf of a parameter pytree lives in one flat vector ``[P]``.

    A learner keeps each network's parameters as one vector: the gradient
    estimates and the fixed-point states are then vectors ``[P]`` too, and
    every whole-state operation (the fixed-point module's reductions and
    updates, the fault-isolation and masking selects, stacking θ with θ*) is
    one array operation instead of one per leaf.

    Attributes:
      treedef: the structure of the (flax) parameter tree.
      shapes: each leaf's shape, in ``treedef`` order.
    """

    treedef: Any
    shapes: tuple[tuple[int, ...], ...]

    @classmethod
    def of(cls, tree: Any) -> FlatLayout:
        """The layout of ``tree`` (arrays or ``ShapeDtypeStruct``)."""
        leaves, treedef = jax.tree.flatten(tree)
        return cls(treedef=treedef, shapes=tuple(tuple(x.shape) for x in leaves))

    @property
    def size(self) -> int:
        """P, the length of the flat vector."""
        return sum(math.prod(s) for s in self.shapes)

    def ravel(self, tree: Any) -> jax.Array:
        """``tree -> [P]`` (leaves ravelled and concatenated in treedef order)."""
        leaves = jax.tree.leaves(tree)
        return jnp.concatenate([jnp.ravel(x) for x in leaves])

    def unravel(self, flat: jax.Array) -> Any:
        """``[P] -> tree``: static slices of ``flat``, reshaped."""
        leaves, start = [], 0
        for shape in self.shapes:
            stop = start + math.prod(shape)
            leaves.append(flat[start:stop].reshape(shape))
            start = stop
        return jax.tree.unflatten(self.treedef, leaves)


@dataclasses.dataclass(frozen=True)
class AcerNetworks:
    """Actor μ(s; θ) ``[O] -> [A]`` and critic V̄(s; ν) ``[O] -> []``.

    Each network's parameters are one vector ``[P]`` (:class:`FlatLayout`);
    ``actor_tree`` / ``critic_tree`` give back the flax trees.
    """

    actor: MLP
    critic: MLP
    observation_size: int

    def _layouts(self) -> tuple[FlatLayout, FlatLayout]:
        key = jax.random.key(0)
        dummy = jax.ShapeDtypeStruct((self.observation_size,), jnp.float32)
        return (
            FlatLayout.of(jax.eval_shape(self.actor.init, key, dummy)),
            FlatLayout.of(jax.eval_shape(self.critic.init, key, dummy)),
        )

    def init(self, key: jax.Array) -> tuple[jax.Array, jax.Array]:
        """``(θ [P_A], ν [P_C])`` from one key (one split per network)."""
        key_actor, key_critic = jax.random.split(key)
        dummy = jnp.zeros((self.observation_size,), jnp.float32)
        actor = self.actor.init(key_actor, dummy)
        critic = self.critic.init(key_critic, dummy)
        actor_layout, critic_layout = self._layouts()
        return actor_layout.ravel(actor), critic_layout.ravel(critic)

    def actor_tree(self, params: jax.Array) -> Any:
        """θ ``[P_A]`` as the flax parameter tree."""
        return self._layouts()[0].unravel(params)

    def critic_tree(self, params: jax.Array) -> Any:
        """ν ``[P_C]`` as the flax parameter tree."""
        return self._layouts()[1].unravel(params)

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
