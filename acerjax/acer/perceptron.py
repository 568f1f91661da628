"""Explicit forward and backward of the two-layer perceptron on flat parameters.

A replay step needs the gradient at one state sᵢ only (row 0 of the window it
has already run forward). For the paper's perceptron x ↦ W₂ σ(W₁ x + b₁) + b₂
that gradient is a handful of outer products of quantities the window forward
already computed:

    δ_h = (W₂ δ_out) ⊙ σ′(h₀),   ∂W₁ = x₀ ⊗ δ_h,  ∂b₁ = δ_h,
    ∂W₂ = σ(h₀) ⊗ δ_out,         ∂b₂ = δ_out,

so ``gradient_from="explicit"`` skips the extra one-state forward of
``"sample"`` and the W×-sized backward of ``"window"``: on a GPU, where a
replay step is bound by kernel launches, the backward becomes one small
reduction and one elementwise fusion that writes the flat gradient ``[p, P]``.

The points axis ``p`` (θ and its anchor θ*) is explicit in every contraction.
``contraction="dot"`` writes each layer as an ``einsum`` (a matmul: best where
the arithmetic matters, the CPU); ``"reduce"`` as a broadcast product summed
over the contracted axis, which XLA emits as one fusion per layer with the
bias and the activation folded in and no layout transposes for the pair (the
layers are tiny: on a GPU the launch, not the arithmetic, is the cost).
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp

CONTRACTIONS = ("dot", "reduce")

# σ and σ′ expressed through σ's output y (what the forward keeps).
_ACTIVATION = {
    "tanh": (jnp.tanh, lambda y: 1.0 - y * y),
    "logistic": (jax.nn.sigmoid, lambda y: y * (1.0 - y)),
}


def _leaf_slices(layout) -> dict[str, tuple[int, tuple[int, ...]]]:
    """``{"hidden/kernel": (start, shape), …}`` of a flax MLP's flat layout."""
    index_tree = jax.tree.unflatten(layout.treedef, list(range(len(layout.shapes))))
    starts, start = [], 0
    for shape in layout.shapes:
        starts.append(start)
        start += math.prod(shape)
    found = {}
    for path, index in jax.tree_util.tree_flatten_with_path(index_tree)[0]:
        names = [getattr(k, "key", str(k)) for k in path]
        found["/".join(names[-2:])] = (starts[index], layout.shapes[index])
    return found


@dataclasses.dataclass(frozen=True)
class FlatPerceptron:
    """Where W₁ ``[O, H]``, b₁ ``[H]``, W₂ ``[H, A]``, b₂ ``[A]`` sit in θ ``[P]``.

    Attributes:
      slices: ``name -> (start, shape)`` for ``hidden/kernel``,
        ``hidden/bias``, ``output/kernel``, ``output/bias``.
      activation: ``"tanh"`` or ``"logistic"``.
      contraction: ``"dot"`` or ``"reduce"`` (module docstring).
    """

    slices: tuple[tuple[str, int, tuple[int, ...]], ...]
    activation: str
    contraction: str = "dot"

    @classmethod
    def from_layout(cls, layout, activation: str, contraction: str = "dot"):
        """From a :class:`acerjax.acer.networks.FlatLayout` of a flax MLP."""
        if contraction not in CONTRACTIONS:
            raise ValueError(
                f"contraction must be one of {CONTRACTIONS}, got {contraction!r}"
            )
        found = _leaf_slices(layout)
        names = ("hidden/kernel", "hidden/bias", "output/kernel", "output/bias")
        missing = [n for n in names if n not in found]
        if missing or len(found) != len(names):
            raise ValueError(f"not a two-layer perceptron layout: {sorted(found)}")
        return cls(
            slices=tuple((n, *found[n]) for n in names),
            activation=activation,
            contraction=contraction,
        )

    @property
    def size(self) -> int:
        """P."""
        return sum(math.prod(shape) for _, _, shape in self.slices)

    def unpack(self, params: jax.Array) -> tuple[jax.Array, ...]:
        """``[p, P] -> (W₁ [p, O, H], b₁ [p, H], W₂ [p, H, A], b₂ [p, A])``."""
        lead = params.shape[:-1]
        out = []
        for _, start, shape in self.slices:
            size = math.prod(shape)
            out.append(params[..., start : start + size].reshape(*lead, *shape))
        return tuple(out)

    def _hidden_pre(self, x, w1):
        """``[n, O] × [p, O, H] -> [p, n, H]``."""
        if self.contraction == "dot":
            return jnp.einsum("no,poh->pnh", x, w1)
        return jnp.sum(x[None, :, :, None] * w1[:, None, :, :], axis=2)

    def _output(self, hidden, w2):
        """``[p, n, H] × [p, H, A] -> [p, n, A]``."""
        if self.contraction == "dot":
            return jnp.einsum("pnh,pha->pna", hidden, w2)
        return jnp.sum(hidden[:, :, :, None] * w2[:, None, :, :], axis=2)

    def forward(self, params: jax.Array, x: jax.Array) -> tuple[jax.Array, jax.Array]:
        """Both layers at p points on n shared inputs.

        Args:
          params: ``[p, P]``.
          x: ``[n, O]``.

        Returns:
          ``(hidden [p, n, H], out [p, n, A])`` with hidden = σ(W₁ᵀx + b₁).
        """
        w1, b1, w2, b2 = self.unpack(params)
        act, _ = _ACTIVATION[self.activation]
        hidden = act(self._hidden_pre(x, w1) + b1[:, None, :])
        out = self._output(hidden, w2) + b2[:, None, :]
        return hidden, out

    def backward(
        self,
        params: jax.Array,
        x: jax.Array,
        hidden: jax.Array,
        d_out: jax.Array,
    ) -> jax.Array:
        """∂/∂θ of ⟨d_out, out(x; θ)⟩ at p points, from the forward's hidden units.

        Args:
          params: ``[p, P]``.
          x: ``[O]``, the one input.
          hidden: ``[p, H]``, σ(W₁ᵀx + b₁) at each point (from :meth:`forward`).
          d_out: ``[p, A]``, the cotangent of the output.

        Returns:
          ``[p, P]``, the gradient in the flat layout (equal to a VJP of the
          forward, up to rounding).
        """
        _, _, w2, _ = self.unpack(params)
        _, slope = _ACTIVATION[self.activation]
        d_hidden = jnp.sum(w2 * d_out[:, None, :], axis=-1) * slope(hidden)  # [p, H]
        grads = {
            "hidden/kernel": x[None, :, None] * d_hidden[:, None, :],
            "hidden/bias": d_hidden,
            "output/kernel": hidden[:, :, None] * d_out[:, None, :],
            "output/bias": d_out,
        }
        # Concatenated in the layout's order (sorted by start).
        ordered = sorted(self.slices, key=lambda s: s[1])
        p = params.shape[0]
        return jnp.concatenate([grads[n].reshape(p, -1) for n, _, _ in ordered], -1)
