"""Randomised truncated estimators (eqs. 8 and 9): K sampling and the coefficient z.

For a sampled database index i and K ~ Geom(ρ), both estimators multiply one
gradient by the same scalar

    z = Σ_{k=0}^{K} α^k d_{i+k}(ν) · min{Π_{j=0}^{k} π(a_{i+j}; s_{i+j}, θ)/π_{i+j}, b},
    d_j(ν) = r_j + γ V̄(s_{j+1}; ν) − V̄(s_j; ν),

    φ̂ᵢ = ∇_θ ln π(aᵢ; sᵢ, θ) · z   (eq. 8),     ψ̂ᵢ = ∇_ν V̄(sᵢ; ν) · z   (eq. 9).

The sum runs over the window of tuples i, i+1, … (at most W = K_max + 1),
with masks: it stops at the first tuple after which the trajectory cannot
continue (end of episode, newest tuple in the database), after tuple K and at
the window's end. A terminal s_{j+1} has value 0; a time-limit cut bootstraps
from V̄(s_{j+1}) and stops. :func:`accumulate_coefficient` adds a block of
rows to a partial sum, so a replay step evaluates the networks only on the
rows it needs (:mod:`acerjax.acer.replay_step`).

**Bias of the window.** K is clipped at K_max: the estimate equals the paper's
except when K > K_max, an event of probability ρ^(K_max+1) (< 10⁻⁴ for the
presets, validated by :func:`acerjax.acer.config.validate_hparams`); then the
terms k > K_max — each weighted by α^k ≤ α^(K_max+1) — are dropped.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax.typing import ArrayLike


def truncation_from_bits(bits: jax.Array, rho: ArrayLike, k_max: int) -> jax.Array:
    """K ~ Geom(ρ), P(K = m) = (1 − ρ) ρ^m, clipped at ``k_max``, from 32 random bits.

    Math:
      U = (⌊bits / 2⁸⌋ + 1) · 2⁻²⁴ is uniform on the 2²⁴-point grid of (0, 1];
      K = ⌊ln U / ln ρ⌋, so P(K ≥ m) = P(U ≤ ρ^m) = ρ^m up to the grid step.

    Args:
      bits: a uint32 scalar of random bits.
      rho: ρ ∈ [0, 1) (a leaf: may be traced).
      k_max: static clip.

    Returns:
      int32 scalar in ``[0, k_max]``. One draw from a key:
      ``truncation_from_bits(jax.random.bits(key, (), jnp.uint32), rho, k_max)``.

    Example:
      >>> int(truncation_from_bits(jnp.uint32(12345), 0.0, 5))
      0

    References:
      Wawrzyński & Tanwani (2013), eq. (8), footnote 1.
    """
    # U ∈ (0, 1]: ln never sees 0. For ρ = 0, ln ρ = −inf and ln U / −inf = 0
    # (or −0): K = 0, as P(K = 0) = 1.
    top = (jnp.asarray(bits, jnp.uint32) >> 8).astype(jnp.float32)
    u = (top + 1.0) * jnp.float32(2.0**-24)
    k = jnp.floor(jnp.log(u) / jnp.log(jnp.asarray(rho, jnp.float32)))
    return jnp.minimum(k, k_max).astype(jnp.int32)


def prefix_sum(x: ArrayLike) -> jax.Array:
    """Inclusive prefix sums ``[..., W] -> [..., W]`` as one masked reduction.

    ``out[k] = Σ_{j ≤ k} x[j]``, summed as a ``[W, W]`` lower-triangular
    select and one reduction over j. For the short windows of a replay step
    (W ≈ 40–90) this is one fused kernel, where ``jnp.cumsum`` lowers on the
    CPU and the GPU to several (a blocked reduce-window: pad, two window
    reductions, slices) — and a replay step on a GPU is bound by kernel
    launches.

    Example:
      >>> prefix_sum(jnp.array([1.0, 2.0, 3.0])).tolist()
      [1.0, 3.0, 6.0]
    """
    x = jnp.asarray(x)
    w = x.shape[-1]
    lower = jnp.arange(w)[None, :] <= jnp.arange(w)[:, None]  # [k, j]: j ≤ k
    return jnp.sum(jnp.where(lower, x[..., None, :], 0), axis=-1)


class CoefficientSum(NamedTuple):
    """A partial sum of z over the first rows of a window (carried block to block).

    Attributes:
      z: ``[...]`` Σ α^k d_k min{Π_{j≤k} ratio_j, b} over the rows so far.
      log_prod: ``[...]`` Σ ln ratio_j over the rows so far (the running
        product of the importance ratios, as a logarithm).
      alive: bool ``[]``, no row so far ended the trajectory: the next row
        may still count.
    """

    z: jax.Array
    log_prod: jax.Array
    alive: jax.Array

    @classmethod
    def empty(cls, shape: tuple[int, ...] = ()) -> CoefficientSum:
        """The sum over no rows."""
        zeros = jnp.zeros(shape, jnp.float32)
        return cls(z=zeros, log_prod=zeros, alive=jnp.bool_(True))


def accumulate_coefficient(
    acc: CoefficientSum,
    start: ArrayLike,
    rewards: ArrayLike,
    values: ArrayLike,
    next_values: ArrayLike,
    log_ratios: ArrayLike,
    terminated: ArrayLike,
    ended: ArrayLike,
    K: ArrayLike,
    *,
    gamma: ArrayLike,
    alpha: ArrayLike,
    b: ArrayLike,
) -> CoefficientSum:
    """Add rows ``start … start + B − 1`` of a window to a partial sum of z.

    Math:
      row k = start + j counts iff k ≤ K and no earlier row ended the
      trajectory (the row that ends it still counts); it adds
      α^k (r_k + γ (1 − terminated_k) V̄'_k − V̄_k) · min{exp(Σ_{j≤k} ln ratio_j), b}.
      The product is kept as a sum of logarithms, which neither overflows nor
      turns into inf · 0 = NaN when some ratios are huge and others tiny.

    Args:
      acc: the sum over rows ``0 … start − 1`` (:meth:`CoefficientSum.empty`
        for ``start = 0``).
      start: int scalar, the window row of this block's first row.
      rewards, terminated, ended: ``[B]`` of the block's rows.
      values, next_values: ``[..., B]``, V̄(s_k), V̄(s_{k+1}) (leading axes:
        points of the critic).
      log_ratios: ``[..., B]``, ln π(a_k; s_k, θ) − ln π_k (leading axes:
        points of the actor; broadcast against ``values``).
      K: int scalar, the drawn truncation.
      gamma, alpha, b: γ, α and the bound b > 1.

    Returns:
      The sum over rows ``0 … start + B − 1`` (stop-gradient).

    References:
      Wawrzyński & Tanwani (2013), eqs. (8) and (9).
    """
    rewards, values, next_values, log_ratios = (
        jax.lax.stop_gradient(jnp.asarray(x, jnp.float32))
        for x in (rewards, values, next_values, log_ratios)
    )
    terminated = jnp.asarray(terminated, bool)
    ended = jnp.asarray(ended, bool)
    (block,) = rewards.shape
    j = jnp.arange(block)
    k = jnp.asarray(start, jnp.int32) + j
    # Row j counts iff j ≤ the block's first ended row (one min-reduction, not
    # a cumsum) and the rows before the block left the trajectory alive.
    first_end = jnp.min(jnp.where(ended, j, block))
    include = acc.alive & (k <= K) & (j <= first_end)
    d = rewards + gamma * jnp.where(terminated, 0.0, next_values) - values
    # Σ ln ratios over the included rows only: excluded (possibly stale)
    # entries must not leak into the product.
    log_ratios = jnp.where(include, log_ratios, 0.0)
    log_prod = acc.log_prod[..., None] + prefix_sum(log_ratios)
    weight = jnp.exp(jnp.minimum(log_prod, jnp.log(b)))
    discount = jnp.asarray(alpha, jnp.float32) ** k
    terms = jnp.where(include, discount * d * weight, 0.0)
    return CoefficientSum(
        z=jax.lax.stop_gradient(acc.z + jnp.sum(terms, axis=-1)),
        log_prod=jax.lax.stop_gradient(log_prod[..., -1]),
        alive=acc.alive & (first_end == block),
    )


def randomized_truncated_coefficient(
    rewards: ArrayLike,
    values: ArrayLike,
    next_values: ArrayLike,
    ratios: ArrayLike,
    terminated: ArrayLike,
    ended: ArrayLike,
    K: ArrayLike,
    *,
    gamma: ArrayLike,
    alpha: ArrayLike,
    b: ArrayLike,
) -> jax.Array:
    """The scalar z of the randomised truncated estimators over one window.

    The whole window as one block of :func:`accumulate_coefficient` (which
    takes the ratios as logarithms, the overflow-safe form).

    Math:
      z = Σ_{k=0}^{k_end} α^k (r_k + γ (1 − terminated_k) V̄'_k − V̄_k) ·
      min{Π_{j≤k} ratio_j, b},  k_end = min(K, first k with ended_k, W − 1).

    Args:
      rewards, values, next_values: ``[W]``, r_{i+j}, V̄(s_{i+j}; ν) and
        V̄(s_{i+j+1}; ν) of the true next state (index 0 = the sampled tuple i).
      ratios: ``[W]``, π(a_{i+j}; s_{i+j}, θ) / π_{i+j}.
      terminated: ``[W]`` bool, s_{i+j+1} is terminal (its value counts as 0).
      ended: ``[W]`` bool, the trajectory cannot continue after j (terminal,
        time-limit cut, newest tuple in the database).
      K, gamma, alpha, b: the drawn truncation, γ, α, the bound b > 1.

    Returns:
      z, a float32 scalar, constant for the gradients (stop-gradient).

    Example:
      >>> z = randomized_truncated_coefficient(
      ...     jnp.array([1.0, 1.0]), jnp.zeros(2), jnp.zeros(2), jnp.ones(2),
      ...     jnp.array([False, False]), jnp.array([False, True]), 5,
      ...     gamma=0.9, alpha=0.5, b=2.0)
      >>> float(z)  # 1 + 0.5 * 1
      1.5

    References:
      Wawrzyński & Tanwani (2013), eqs. (8) and (9); Wawrzyński (2009).
    """
    acc = accumulate_coefficient(
        CoefficientSum.empty(),
        0,
        rewards,
        values,
        next_values,
        jnp.log(jnp.asarray(ratios, jnp.float32)),
        terminated,
        ended,
        K,
        gamma=gamma,
        alpha=alpha,
        b=b,
    )
    return acc.z
