"""The arithmetic of one fused replay step, on padded tiles (kernel body pieces).

Plain ``jnp`` on values, written for Triton's lowering rules: every array has
power-of-two sizes (padding is masked to exact zeros), no loaded value is
sliced (row 0 of a block is picked by a mask and a contraction), 2-D tiles
and 1-D row vectors only, and f32 dots at ``HIGHEST`` precision (Triton
would use TF32 otherwise). The same functions run in Pallas interpret mode.

Shapes: a block holds ``R`` window rows; ``O``, ``H``, ``A`` are the padded
observation, hidden and output sizes. The actor's perceptron is
``w1 [O, H]``, ``b1 [1, H]``, ``w2 [H, A]``, ``b2 [1, A]``; the critic's
output layer is a row, ``w2 [1, H]``, ``b2 [1, 1]``.

References:
  Wawrzyński & Tanwani (2013), eqs. (8), (9), Algorithm 3; the reference
  implementations ``acerjax.acer.estimators.accumulate_coefficient``
  and ``acerjax.optim.fixed_point.fixed_point_step``.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp

from acerjax.optim._tree import TINY
from acerjax.optim.fixed_point_options import period_end_scale

_HIGHEST = jax.lax.Precision.HIGHEST
_INF = float("inf")
# Stands in for −inf in masked maxima (inf arithmetic is avoided in kernels).
_NEG = -1e30


class Perceptron(NamedTuple):
    """One network's padded parameters (or a parameter-shaped sum)."""

    w1: jax.Array  # [O, H]
    b1: jax.Array  # [1, H]
    w2: jax.Array  # [H, A] (actor) or [1, H] (critic)
    b2: jax.Array  # [1, A] (actor) or [1, 1] (critic)


class FixedPointScalars(NamedTuple):
    """The scalars of an ``acerjax.optim.FixedPointState``, all float32 ``[]``.

    Integer counters (count, num_periods, num_halvings) are exact in float32
    below 2²⁴.
    """

    step_size: jax.Array
    count: jax.Array
    peak_anchor_sq_norm: jax.Array
    sq_norm_sum: jax.Array
    sq_norm_weight: jax.Array
    cross_sum: jax.Array
    cross_weight: jax.Array
    prev_period_length: jax.Array
    num_periods: jax.Array
    scale: jax.Array
    num_halvings: jax.Array
    scale_ratio: jax.Array


class FixedPointLeaves(NamedTuple):
    """The numeric hyperparameters of one fixed-point module (float32 ``[]``)."""

    alpha0: jax.Array
    alpha1: jax.Array
    alpha2: jax.Array
    kappa0: jax.Array
    k0: jax.Array
    n_min: jax.Array
    period_growth: jax.Array
    eps: jax.Array
    min_step_size: jax.Array
    scaling: jax.Array  # the options' codes (fixed_point_options.OPTION_CHOICES)
    hbar_floor: jax.Array
    increment: jax.Array


class NetState(NamedTuple):
    """A network and its fixed-point state: θ, θ*, G, G* and the scalars."""

    params: Perceptron
    anchor: Perceptron
    grad_sum: Perceptron
    anchor_grad_sum: Perceptron
    scalars: FixedPointScalars


def dot(a: jax.Array, b: jax.Array) -> jax.Array:
    """``[m, k] × [k, n] -> [m, n]`` in full f32."""
    return jnp.dot(a, b, precision=_HIGHEST, preferred_element_type=jnp.float32)


def dot_tn(a: jax.Array, b: jax.Array) -> jax.Array:
    """``aᵀ b``: ``[k, m] × [k, n] -> [m, n]`` in full f32."""
    dims = (((0,), (0,)), ((), ()))
    return jax.lax.dot_general(
        a, b, dims, precision=_HIGHEST, preferred_element_type=jnp.float32
    )


def dot_nt(a: jax.Array, b: jax.Array) -> jax.Array:
    """``a bᵀ``: ``[m, k] × [n, k] -> [m, n]`` in full f32."""
    dims = (((1,), (1,)), ((), ()))
    return jax.lax.dot_general(
        a, b, dims, precision=_HIGHEST, preferred_element_type=jnp.float32
    )


def indicator(condition: jax.Array) -> jax.Array:
    """1.0 where ``condition`` holds, else 0.0 (float32).

    A cast, not ``jnp.where(c, 1.0, 0.0)``: Triton's lowering of a select
    between two weakly typed constants yields a boolean (jax 0.10.2).
    """
    return condition.astype(jnp.float32)


def is_finite(x: jax.Array) -> jax.Array:
    """``|x| < inf`` (False for ±inf and NaN)."""
    return jnp.abs(x) < _INF


def activate(pre: jax.Array, activation: str, mask: jax.Array) -> jax.Array:
    """σ(pre), exactly 0 where ``mask`` is False (padded hidden units)."""
    h = jnp.tanh(pre) if activation == "tanh" else 1.0 / (1.0 + jnp.exp(-pre))
    return jnp.where(mask, h, 0.0)


def slope(h: jax.Array, activation: str) -> jax.Array:
    """σ′ through σ's output h."""
    return 1.0 - h * h if activation == "tanh" else h * (1.0 - h)


def actor_forward(p: Perceptron, x: jax.Array, activation: str, hidden_mask):
    """``x [R, O] -> (hidden [R, H], mu [R, A])``."""
    h = activate(dot(x, p.w1) + p.b1, activation, hidden_mask)
    return h, dot(h, p.w2) + p.b2


def critic_forward(p: Perceptron, x: jax.Array, activation: str, hidden_mask):
    """``x [R, O] -> (hidden [R, H], V [R])``."""
    h = activate(dot(x, p.w1) + p.b1, activation, hidden_mask)
    return h, jnp.sum(h * p.w2, axis=1) + jnp.sum(p.b2)


def softmax_log_prob(mu, action, out_mask, temperature):
    """``(ln π(a) [R], π [R, A])`` of the softmax over μ/τ on the unpadded outputs.

    ``action`` ``[R]`` holds action indices as floats (the database's column).
    """
    logits = mu / temperature
    top = jnp.max(jnp.where(out_mask, logits, _NEG), axis=1)
    shifted = logits - top[:, None]
    expd = jnp.where(out_mask, jnp.exp(shifted), 0.0)
    total = jnp.sum(expd, axis=1)
    log_all = shifted - jnp.log(total)[:, None]
    columns = jax.lax.broadcasted_iota(jnp.float32, mu.shape, 1)
    chosen = columns == action[:, None]
    return jnp.sum(jnp.where(chosen, log_all, 0.0), axis=1), expd / total[:, None]


def gaussian_log_prob(mu, action, sigma, dim: int):
    """ln N(a; μ, σ²I) ``[R]``; padded columns hold a = μ = 0 (add nothing)."""
    z = (action - mu) / sigma
    constant = dim * (jnp.log(sigma) + 0.5 * math.log(2.0 * math.pi))
    return -0.5 * jnp.sum(z * z, axis=1) - constant


def penalty_slope(mu, coef, bound):
    """∂/∂μ of c Σ max{0, |μ| − bound}²."""
    excess = jnp.maximum(0.0, jnp.abs(mu) - bound)
    return 2.0 * coef * excess * jnp.sign(mu)


def actor_backward(p: Perceptron, x, h, d_mu, activation: str) -> Perceptron:
    """∂/∂θ of Σ_rows ⟨d_mu, μ(x; θ)⟩; rows of ``d_mu`` other than the sample are 0.

    The contractions over the block's rows are exact outer products of row 0
    (every other term is an exact zero).
    """
    d_hidden = dot_nt(d_mu, p.w2) * slope(h, activation)  # [R, H]
    return Perceptron(
        w1=dot_tn(x, d_hidden),
        b1=jnp.sum(d_hidden, axis=0, keepdims=True),
        w2=dot_tn(h, d_mu),
        b2=jnp.sum(d_mu, axis=0, keepdims=True),
    )


def critic_backward(p: Perceptron, x, h, d_v, activation: str) -> Perceptron:
    """∂/∂ν of Σ_rows d_v V(x; ν); ``d_v [R, 1]`` is 0 off the sampled row."""
    d_hidden = d_v * p.w2 * slope(h, activation)  # [R, H]
    return Perceptron(
        w1=dot_tn(x, d_hidden),
        b1=jnp.sum(d_hidden, axis=0, keepdims=True),
        w2=jnp.sum(h * d_v, axis=0, keepdims=True),
        b2=jnp.sum(d_v, axis=0, keepdims=True),
    )


def window_mask(ended, k, truncation, seen_end, strict_lower):
    """``(include [R], seen_end')``: rows summed into z, and "an earlier row ended".

    Row k is summed iff k ≤ K and no row before k ended the trajectory (the
    reference's k ≤ first ended index), carried across blocks by ``seen_end``
    (float 0/1).
    """
    ended_f = indicator(ended)
    before = jnp.sum(jnp.where(strict_lower, ended_f[None, :], 0.0), axis=1)
    include = (k <= truncation) & (before + seen_end == 0.0)
    return include, jnp.maximum(seen_end, jnp.max(ended_f))


def coefficient_block(acc, d, log_ratio, include, k_float, *, alpha, log_b, lower):
    """Add one block's terms to ``acc = (z, Σ ln ratios so far)`` (eqs. 8, 9).

    z = Σ_k α^k d_k min{exp(Σ_{j≤k} ln ratio_j), b} over the included rows.
    """
    z, log_prod = acc
    log_ratio = jnp.where(include, log_ratio, 0.0)
    prefix = log_prod + jnp.sum(jnp.where(lower, log_ratio[None, :], 0.0), axis=1)
    weight = jnp.exp(jnp.minimum(prefix, log_b))
    terms = jnp.where(include, jnp.power(alpha, k_float) * d * weight, 0.0)
    return z + jnp.sum(terms), log_prod + jnp.sum(log_ratio)


def _tree_sum(fn, *trees) -> jax.Array:
    """Σ over leaves of Σ fn(leaves) (padding is zero in every tree)."""
    total = jnp.float32(0.0)
    for leaves in zip(*trees, strict=True):
        total = total + jnp.sum(fn(*leaves))
    return total


def _map_leaves(fn, *trees) -> tuple:
    """``fn`` leaf by leaf over matching tuples of tiles."""
    return tuple(fn(*leaves) for leaves in zip(*trees, strict=True))


class FixedPointSums(NamedTuple):
    """The five squared norms and inner products one fixed-point step needs.

    Sums over every parameter (float32 ``[]``); they add over disjoint parts
    of the parameters, so a kernel can form them piece by piece
    (:func:`fixed_point_sums` of each piece, added).
    """

    gs_sq: jax.Array  # |g*|²
    gs_cross: jax.Array  # ⟨g*, G*⟩ before the step
    s_sq: jax.Array  # |G* + g*|²
    d_sq: jax.Array  # |(G + g) − (G* + g*)|²
    cross: jax.Array  # ⟨G* + g*, G + g⟩


class FixedPointMove(NamedTuple):
    """The decisions of one fixed-point step (scalars) that move the tiles."""

    move: jax.Array  # the anchor moves: θ* ← θ* − β_old G
    reset: jax.Array  # G, G* restart at 0
    beta_old: jax.Array
    beta: jax.Array


def fixed_point_sums(grad_sum, anchor_grad_sum, grads, grads_at_anchor):
    """:class:`FixedPointSums` over the leaves given (tuples of matching tiles)."""
    new_sum = _map_leaves(jnp.add, grad_sum, grads)
    new_anchor_sum = _map_leaves(jnp.add, anchor_grad_sum, grads_at_anchor)
    return FixedPointSums(
        gs_sq=_tree_sum(lambda a: a * a, grads_at_anchor),
        gs_cross=_tree_sum(jnp.multiply, grads_at_anchor, anchor_grad_sum),
        s_sq=_tree_sum(lambda a: a * a, new_anchor_sum),
        d_sq=_tree_sum(lambda a, b: (a - b) * (a - b), new_sum, new_anchor_sum),
        cross=_tree_sum(jnp.multiply, new_anchor_sum, new_sum),
    )


def add_sums(a: FixedPointSums, b: FixedPointSums) -> FixedPointSums:
    return FixedPointSums(*(x + y for x, y in zip(a, b, strict=True)))


def fixed_point_scalars(
    s: FixedPointScalars, sums: FixedPointSums, hp: FixedPointLeaves
) -> tuple[FixedPointScalars, FixedPointMove]:
    """The scalar half of FP_LOOP(g*, g): the new scalars and the tiles' moves."""
    count = s.count + 1.0
    gs_sq, gs_cross, s_sq, d_sq, cross = sums

    finite = is_finite(gs_sq) & is_finite(gs_cross)
    sq_sum = s.sq_norm_sum + jnp.where(finite, gs_sq, 0.0)
    sq_weight = s.sq_norm_weight + indicator(finite)
    cross_sum = s.cross_sum + jnp.where(finite, gs_cross, 0.0)
    cross_weight = s.cross_weight + jnp.where(finite, s.count, 0.0)
    peak = jnp.maximum(s.peak_anchor_sq_norm, s_sq)

    kappa = jnp.where(s.num_periods < hp.k0, hp.kappa0, 1.0)
    unstable = ~(d_sq <= kappa * peak) | ~is_finite(peak)
    informed = (cross_sum > 0) & (
        count * (cross_sum / cross_weight) >= sq_sum / sq_weight
    )
    too_long = count >= hp.period_growth * s.prev_period_length
    end = ~unstable & (count >= hp.n_min) & (informed | too_long)

    c = cross / (s_sq * (1.0 + hp.eps) + TINY)
    delta = s_sq * (hp.alpha0 - (1.0 - c) * (1.0 - c))
    factor, new_hbar = period_end_scale(
        s_sq,
        delta,
        s.scale,
        hp.alpha1,
        scaling=hp.scaling,
        hbar_floor=hp.hbar_floor,
        increment=hp.increment,
    )
    s_scaled = s_sq / (1.0 - hp.alpha1)

    bad_factor = end & ~(factor > 0)
    halve = unstable | bad_factor
    advance = end & ~bad_factor
    reset = halve | advance

    beta_old = s.step_size
    beta = jnp.where(halve, 0.5 * beta_old, beta_old)
    beta = jnp.where(advance, beta_old * factor, beta)
    beta = jnp.maximum(beta, hp.min_step_size)

    def keep(x):
        return jnp.where(advance, hp.alpha2 * x, x)

    num_periods = s.num_periods + indicator(advance)
    move = advance & (num_periods > hp.k0)
    scalars = FixedPointScalars(
        step_size=beta,
        count=jnp.where(reset, 0.0, count),
        peak_anchor_sq_norm=jnp.where(reset, 0.0, peak),
        sq_norm_sum=keep(sq_sum),
        sq_norm_weight=keep(sq_weight),
        cross_sum=keep(cross_sum),
        cross_weight=keep(cross_weight),
        prev_period_length=jnp.where(advance, count, s.prev_period_length),
        num_periods=num_periods,
        scale=jnp.where(advance, new_hbar, s.scale),
        num_halvings=s.num_halvings + indicator(halve),
        scale_ratio=jnp.where(
            advance, s_scaled / jnp.maximum(new_hbar, TINY), s.scale_ratio
        ),
    )
    return scalars, FixedPointMove(move, reset, beta_old, beta)


def fixed_point_tiles(anchor, grad_sum, anchor_grad_sum, grads, grads_at_anchor, mv):
    """The elementwise half of FP_LOOP: ``(θ_next, θ*, G, G*)`` after the step.

    Any matching tuples of tiles (whole networks or pieces of them).
    """
    grad_sum = _map_leaves(jnp.add, grad_sum, grads)
    anchor_grad_sum = _map_leaves(jnp.add, anchor_grad_sum, grads_at_anchor)
    anchor = _map_leaves(
        lambda a, g: jnp.where(mv.move, a - mv.beta_old * g, a), anchor, grad_sum
    )
    grad_sum = _map_leaves(lambda g: jnp.where(mv.reset, 0.0, g), grad_sum)
    anchor_grad_sum = _map_leaves(
        lambda g: jnp.where(mv.reset, 0.0, g), anchor_grad_sum
    )
    next_point = _map_leaves(lambda a, g: a - mv.beta * g, anchor, grad_sum)
    return next_point, anchor, grad_sum, anchor_grad_sum


def fixed_point_update(
    net: NetState,
    grads: Perceptron,
    grads_at_anchor: Perceptron,
    hp: FixedPointLeaves,
) -> tuple[Perceptron, NetState]:
    """FP_LOOP(g*, g): ``acerjax.optim.fixed_point_step`` on padded tiles.

    Returns ``(θ_next, state)`` with θ_next = θ* − βG of the new state; the
    state's ``params`` are left for :func:`step_rule` to set.
    """
    sums = fixed_point_sums(net.grad_sum, net.anchor_grad_sum, grads, grads_at_anchor)
    scalars, mv = fixed_point_scalars(net.scalars, sums, hp)
    next_point, anchor, grad_sum, anchor_grad_sum = fixed_point_tiles(
        net.anchor, net.grad_sum, net.anchor_grad_sum, grads, grads_at_anchor, mv
    )
    wrap = Perceptron._make
    return wrap(next_point), NetState(
        net.params, wrap(anchor), wrap(grad_sum), wrap(anchor_grad_sum), scalars
    )


def step_rule_tiles(points, fp_points, grads, step_size, use_fixed_point):
    """The tiles of :func:`step_rule`: ``(θ, θ*, G, G*)`` after the step.

    ``points`` = (θ, θ*, G, G*) before, ``fp_points`` = (θ_next, θ*, G, G*)
    of :func:`fixed_point_tiles`: tuples of matching tiles.
    """
    params, anchor, grad_sum, anchor_grad_sum = points
    next_point, fp_anchor, fp_grad_sum, fp_anchor_grad_sum = fp_points

    def pick(a, b):
        return jnp.where(use_fixed_point, a, b)

    fp_params = _map_leaves(lambda p, n: p + (n - p), params, next_point)
    sgd_params = _map_leaves(lambda p, g: p - step_size * g, params, grads)
    return (
        _map_leaves(pick, fp_params, sgd_params),
        _map_leaves(pick, fp_anchor, anchor),
        _map_leaves(pick, fp_grad_sum, grad_sum),
        _map_leaves(pick, fp_anchor_grad_sum, anchor_grad_sum),
    )


def step_rule(
    net: NetState,
    grads: Perceptron,
    grads_at_anchor: Perceptron,
    hp: FixedPointLeaves,
    step_size: jax.Array,
    use_fixed_point: jax.Array,
) -> NetState:
    """Fixed point (Alg. 4) or θ − βg (Alg. 2), chosen by ``use_fixed_point``.

    As ``acerjax.acer.step_rules.FixedPointRule.update``: the fixed-point
    parameters are θ + (θ_next − θ) (optax's ``apply_updates`` of the
    transform's update); a constant learner keeps its fixed-point state.
    """
    next_point, fp = fixed_point_update(net, grads, grads_at_anchor, hp)
    points = (net.params, net.anchor, net.grad_sum, net.anchor_grad_sum)
    fp_points = (next_point, fp.anchor, fp.grad_sum, fp.anchor_grad_sum)
    new = step_rule_tiles(points, fp_points, grads, step_size, use_fixed_point)
    return NetState(
        *(Perceptron._make(x) for x in new),
        scalars=FixedPointScalars(
            *(
                jnp.where(use_fixed_point, a, b)
                for a, b in zip(fp.scalars, net.scalars, strict=True)
            )
        ),
    )


def net_ok(net: NetState) -> jax.Array:
    """The learner's fault test for one network: θ, θ*, β finite; no NaN at all.

    As ``all_finite(θ)`` and ``FixedPointRule.state_ok`` (n′ = +inf is legal).
    """
    finite = _tree_sum(lambda a, b: a * 0.0 + b * 0.0, net.params, net.anchor)
    nan = _tree_sum(
        lambda a, b: indicator(a != a) + indicator(b != b),
        net.grad_sum,
        net.anchor_grad_sum,
    )
    s = net.scalars
    scalars_nan = jnp.float32(0.0)
    for x in s:
        scalars_nan = scalars_nan + indicator(x != x)
    return is_finite(finite) & is_finite(s.step_size) & (nan + scalars_nan == 0.0)
