r"""The fixed-point method of step-size estimation (Wawrzyński & Tanwani 2013).

Algorithm 3 of the paper, as implemented in ``docs/fixed_point.md``: SGD
whose step-size β is held fixed over *estimation periods*. A period starts at a
fixed point (the *anchor*) θ*; for every sample ξ the gradient estimate is taken
at the current point θ and at θ* **with the same sample**, and the two sums

.. math::

  G = \sum_{i<n} g(\theta_{t+i}, \xi_{t+i}), \qquad
  G^* = \sum_{i<n} g(\theta^*, \xi_{t+i}), \qquad \theta_{t+n} = \theta^* - \beta G

are compared. ``‖G − G*‖²`` growing past ``max_i ‖G*_i‖²`` halves β and
restarts the period at θ*; at the end of a period (eqs. 13, 17) β is scaled by
the indicator Δ of eqs. 15–16 and the anchor moves to θ.

All branching is arithmetic selects (``lax.select``, no ``lax.cond``): the update
is one straight line of element-wise ops and five whole-tree reductions, so it
stays cheap when ``vmap``-ed over many learners.

Pure path: :func:`fixed_point_init` / :func:`fixed_point_step` with a
:class:`FixedPointHyperParams`; Optax path: :func:`fixed_point`.
"""

from __future__ import annotations

import numbers
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import optax
from flax import struct

from acerjax.optim._eager_checks import warn_on_misuse
from acerjax.optim._tree import (
    STAT_DTYPE,
    TINY,
    acc_dtype,
    describe,
    is_masked,
    select,
    tree_sums,
)
from acerjax.optim.fixed_point_options import (
    OPTION_CHOICES,
    HbarFloor,
    Increment,
    Scaling,
    period_end_scale,
)


class FixedPointState(NamedTuple):
    """State of :func:`fixed_point` (paper symbols of Algorithm 3 in brackets).

    ``grad_sum``/``anchor_grad_sum`` have the structure of the parameters with
    each leaf in ``promote_types(leaf.dtype, float32)``; ``anchor`` keeps the
    parameters' dtype. Every scalar has a fixed dtype.
    """

    anchor: Any  # [θ*] the fixed point of the current period.
    step_size: jax.Array  # [β] shape=(), dtype=float32.
    grad_sum: Any  # [G] Σ g(θ, ξ) over the period.
    anchor_grad_sum: Any  # [G*] Σ g(θ*, ξ) over the period.
    count: jax.Array  # [n] samples in the period; shape=(), dtype=int32.
    peak_anchor_sq_norm: jax.Array  # [h] max_i ‖G*_i‖²; shape=(), float32.
    sq_norm_sum: jax.Array  # [L] Σ ‖g*‖² (decayed); shape=(), float32.
    sq_norm_weight: jax.Array  # [M] its weight; shape=(), float32.
    cross_sum: jax.Array  # [L'] Σ g*ᵀ G*_prev (eq. 17); shape=(), float32.
    cross_weight: jax.Array  # [M'] Σ n_prev (eq. 17); shape=(), float32.
    prev_period_length: jax.Array  # [n'] +inf before the first; shape=(), float32.
    num_periods: jax.Array  # [k] completed periods; shape=(), dtype=int32.
    scale: jax.Array  # [h̄] 0 before the first period end; shape=(), float32.
    num_halvings: jax.Array  # instability halvings so far; shape=(), int32.
    scale_ratio: jax.Array  # ‖G*‖²(1−α₁)/h̄ of the last period; shape=(), float32.


@struct.dataclass
class FixedPointHyperParams:
    """Hyperparameters of the fixed-point method.

    Every field is a pytree leaf: a numeric field may be a JAX array (e.g.
    ``vmap``-ed over learners). An option (``scaling``, ``hbar_floor``,
    ``increment``) is a choice's name, which picks its formula when the
    update is traced, or its code, the index in :data:`OPTION_CHOICES`
    (:meth:`coded`), which may be an array too: each learner of a batch then
    has its own choice, made by selects, so learners with different choices
    share one compiled program. Both give the same bits. Field meanings:
    see :func:`fixed_point`.
    """

    alpha0: jax.typing.ArrayLike = 0.2
    alpha1: jax.typing.ArrayLike = 0.9
    alpha2: jax.typing.ArrayLike = 0.5
    initial_step_size: jax.typing.ArrayLike = 1.0
    k0: jax.typing.ArrayLike = 3
    kappa0: jax.typing.ArrayLike = 0.5
    n_min: jax.typing.ArrayLike = 2
    period_growth: jax.typing.ArrayLike = 1.5
    eps: jax.typing.ArrayLike = 1e-12
    min_step_size: jax.typing.ArrayLike = 1e-12
    scaling: Scaling | jax.typing.ArrayLike = "max"
    hbar_floor: HbarFloor | jax.typing.ArrayLike = "sq_norm"
    increment: Increment | jax.typing.ArrayLike = "rel"

    def coded(self) -> FixedPointHyperParams:
        """A copy whose options are codes (float32 scalars), not names."""
        return self.replace(
            **{
                name: jnp.float32(OPTION_CHOICES[name].index(value))
                for name in OPTION_CHOICES
                if isinstance(value := getattr(self, name), str)
            }
        )


DEFAULT_HYPERPARAMS = FixedPointHyperParams()  # the paper's values (actor α₀)


def _concrete(x: Any) -> bool:
    return isinstance(x, numbers.Real) and not isinstance(x, bool)


def check_hyperparams(hp: FixedPointHyperParams) -> None:
    """Raises ``ValueError`` naming the first invalid hyperparameter.

    Numeric values are checked only when they are concrete Python/NumPy numbers
    (arrays and tracers pass unchecked, so a caller can ``vmap`` over them).
    """
    checks = (
        ("alpha0", lambda v: v > 0, "> 0"),
        ("alpha1", lambda v: 0 < v < 1, "in (0, 1)"),
        ("alpha2", lambda v: 0 < v <= 1, "in (0, 1]"),
        ("initial_step_size", lambda v: v > 0, "> 0"),
        ("k0", lambda v: v >= 0 and float(v).is_integer(), "an integer >= 0"),
        ("kappa0", lambda v: v > 0, "> 0"),
        ("n_min", lambda v: v >= 2 and float(v).is_integer(), "an integer >= 2"),
        ("period_growth", lambda v: v > 1, "> 1"),
        ("eps", lambda v: v >= 0, ">= 0"),
        ("min_step_size", lambda v: v >= 0, ">= 0"),
    )
    for name, ok, what in checks:
        value = getattr(hp, name)
        if _concrete(value) and not ok(value):
            extra = ""
            if name == "n_min":
                extra = (
                    " (a one-sample period has G == G*, so the instability test"
                    " cannot fire; see docs/fixed_point.md §2)"
                )
            raise ValueError(f"{name} must be {what}, got {value!r}{extra}")
    for name, allowed in OPTION_CHOICES.items():
        value = getattr(hp, name)
        if isinstance(value, str):
            ok = value in allowed
        else:  # a code: concrete ones must index a choice
            ok = not _concrete(value) or (
                float(value).is_integer() and 0 <= value < len(allowed)
            )
        if not ok:
            raise ValueError(
                f"{name} must be one of {allowed} (or its index), got {value!r}"
            )


def _f32(x: jax.typing.ArrayLike) -> jax.Array:
    return jnp.asarray(x).astype(STAT_DTYPE)


def _zeros_acc(params: Any) -> Any:
    return jax.tree.map(lambda p: jnp.zeros(p.shape, acc_dtype(p.dtype)), params)


def fixed_point_init(
    params: Any, hp: FixedPointHyperParams = DEFAULT_HYPERPARAMS
) -> FixedPointState:
    """FP_INITIALIZE(θ₀): the state of a first estimation period anchored at θ₀.

    Args:
      params: the initial parameters θ₀ (any pytree of arrays).
      hp: hyperparameters.

    Returns:
      A :class:`FixedPointState` with ``anchor = params`` and
      ``step_size = hp.initial_step_size``.
    """
    check_hyperparams(hp)
    zero = jnp.zeros((), STAT_DTYPE)
    izero = jnp.zeros((), jnp.int32)
    return FixedPointState(
        anchor=jax.tree.map(jnp.asarray, params),
        step_size=_f32(hp.initial_step_size),
        grad_sum=_zeros_acc(params),
        anchor_grad_sum=_zeros_acc(params),
        count=izero,
        peak_anchor_sq_norm=zero,
        sq_norm_sum=zero,
        sq_norm_weight=zero,
        cross_sum=zero,
        cross_weight=zero,
        prev_period_length=jnp.full((), jnp.inf, STAT_DTYPE),
        num_periods=izero,
        scale=zero,
        num_halvings=izero,
        scale_ratio=zero,
    )


def fixed_point_params(state: FixedPointState) -> Any:
    """The current point θ = θ* − βG, in the anchor's dtype.

    Equals the ``next_params`` returned by the :func:`fixed_point_step` that
    produced ``state`` (bitwise: both are computed by this function).
    """

    def leaf(anchor, g):
        dt = acc_dtype(anchor.dtype)
        beta = state.step_size.astype(dt)
        return (anchor.astype(dt) - beta * g.astype(dt)).astype(anchor.dtype)

    return jax.tree.map(leaf, state.anchor, state.grad_sum)


def fixed_point_step(
    state: FixedPointState,
    grads: Any,
    grads_at_anchor: Any,
    hp: FixedPointHyperParams = DEFAULT_HYPERPARAMS,
) -> tuple[Any, FixedPointState]:
    r"""FP_LOOP(g*, g): one sample of Algorithm 3.

    With :math:`g = g(\theta, \xi)` at the current point and
    :math:`g^* = g(\theta^*, \xi)` at the anchor, for the same sample ξ:

    .. math::

      L \mathrel{+}= \|g^*\|^2,\; M \mathrel{+}= 1,\;
      L' \mathrel{+}= g^{*T} G^*,\; M' \mathrel{+}= n \quad (17) \\
      G \mathrel{+}= g,\; G^* \mathrel{+}= g^*,\; n \mathrel{+}= 1,\;
      h = \max(h, \|G^*\|^2) \\
      \text{halve } \beta \text{ and restart at } \theta^* \text{ unless }
      \|G - G^*\|^2 \le \kappa h \\
      \text{end the period if } n \ge n_{\min} \text{ and }
      (n \ge \tfrac{L/M}{L'/M'} \text{ or } n \ge 1.5 n'):\;
      \beta \leftarrow \beta (1 + \Delta / \bar h), \quad
      \Delta = \alpha_0 \|G^*\|^2 - \|G^* - \mathrm{proj}(G, G^*)\|^2 \quad (15, 16)

    Args:
      state: the current :class:`FixedPointState`.
      grads: g(θ, ξ), at the current point ``fixed_point_params(state)``.
      grads_at_anchor: g(θ*, ξ), at ``state.anchor``, for the same sample ξ.
      hp: hyperparameters (see :func:`fixed_point`).

    Returns:
      ``(next_params, new_state)``: the point at which to evaluate the next
      gradient (θ* − βG, or θ* itself after a halving or at a period end) in the
      anchor's dtype, and the new state.
    """
    a0, a1, a2 = _f32(hp.alpha0), _f32(hp.alpha1), _f32(hp.alpha2)
    k0 = jnp.asarray(hp.k0).astype(jnp.int32)
    n_min = jnp.asarray(hp.n_min).astype(jnp.int32)
    tiny = jnp.asarray(TINY, STAT_DTYPE)

    # Lines 13-16: the period sums.
    count = state.count + 1
    add = lambda s, g: s + g.astype(s.dtype)
    grad_sum = jax.tree.map(add, state.grad_sum, grads)
    anchor_grad_sum = jax.tree.map(add, state.anchor_grad_sum, grads_at_anchor)

    # The five whole-tree reductions, each computed once.
    def products(gs, gs_sum_old, g_sum, gs_sum):
        d = g_sum - gs_sum
        return gs * gs, gs * gs_sum_old, gs_sum * gs_sum, d * d, gs_sum * g_sum

    gs_sq, gs_cross, s_sq, d_sq, cross = tree_sums(
        products, grads_at_anchor, state.anchor_grad_sum, grad_sum, anchor_grad_sum
    )  # ‖g*‖², g*ᵀG*_prev, ‖G*‖², ‖G − G*‖², G*ᵀG

    # Lines 9-12: information statistics (eq. 17 pairs g* with earlier G*).
    # A non-finite sample must not poison L/M, L'/M' forever (they only decay).
    finite = jnp.isfinite(gs_sq) & jnp.isfinite(gs_cross)
    n_old = state.count.astype(STAT_DTYPE)
    sq_sum = state.sq_norm_sum + select(finite, gs_sq, 0.0)
    sq_weight = state.sq_norm_weight + finite.astype(STAT_DTYPE)
    cross_sum = state.cross_sum + select(finite, gs_cross, 0.0)
    cross_weight = state.cross_weight + select(finite, n_old, 0.0)

    peak = jnp.maximum(state.peak_anchor_sq_norm, s_sq)

    # Line 19, NaN-safe: `not (d <= κh)` also fires on NaN/inf.
    kappa = select(state.num_periods < k0, _f32(hp.kappa0), 1.0)
    unstable = ~(d_sq <= kappa * peak) | ~jnp.isfinite(peak)

    # Lines 21-22: end of period (eq. 13), never before n_min samples.
    n = count.astype(STAT_DTYPE)
    informed = (cross_sum > 0) & (n * (cross_sum / cross_weight) >= sq_sum / sq_weight)
    too_long = n >= _f32(hp.period_growth) * state.prev_period_length
    end = ~unstable & (count >= n_min) & (informed | too_long)

    # Eqs. 15-16: Δ = α₀S − ‖G* − proj(G, G*)‖² = S (α₀ − (1 − c)²), c = G*ᵀG/S.
    c = cross / (s_sq * (1.0 + _f32(hp.eps)) + tiny)
    delta = s_sq * (a0 - jnp.square(1.0 - c))
    factor, new_hbar = period_end_scale(
        s_sq,
        delta,
        state.scale,
        a1,
        scaling=hp.scaling,
        hbar_floor=hp.hbar_floor,
        increment=hp.increment,
    )
    s_scaled = s_sq / (1.0 - a1)

    bad_factor = end & ~(factor > 0)  # treated as an instability
    halve = unstable | bad_factor
    advance = end & ~bad_factor
    reset = halve | advance

    beta_old = state.step_size
    beta = select(halve, 0.5 * beta_old, beta_old)
    beta = select(advance, beta_old * factor, beta)
    beta = jnp.maximum(beta, _f32(hp.min_step_size))

    keep = lambda x: select(advance, a2 * x, x)  # lines 27-28
    num_periods = state.num_periods + advance.astype(jnp.int32)
    # θ* := θ after the k₀ data-collection periods (before: θ* stays θ₀).
    move = advance & (num_periods > k0)

    def next_anchor(anchor, g):
        dt = acc_dtype(anchor.dtype)
        theta = anchor.astype(dt) - beta_old.astype(dt) * g
        return select(move, theta.astype(anchor.dtype), anchor)

    zero_if_reset = lambda x: select(reset, jnp.zeros_like(x), x)
    new_state = FixedPointState(
        anchor=jax.tree.map(next_anchor, state.anchor, grad_sum),
        step_size=beta,
        grad_sum=jax.tree.map(zero_if_reset, grad_sum),
        anchor_grad_sum=jax.tree.map(zero_if_reset, anchor_grad_sum),
        count=select(reset, 0, count).astype(jnp.int32),
        peak_anchor_sq_norm=select(reset, 0.0, peak).astype(STAT_DTYPE),
        sq_norm_sum=keep(sq_sum),
        sq_norm_weight=keep(sq_weight),
        cross_sum=keep(cross_sum),
        cross_weight=keep(cross_weight),
        prev_period_length=select(advance, n, state.prev_period_length),
        num_periods=num_periods,
        scale=select(advance, new_hbar, state.scale).astype(STAT_DTYPE),
        num_halvings=state.num_halvings + halve.astype(jnp.int32),
        scale_ratio=select(
            advance, s_scaled / jnp.maximum(new_hbar, tiny), state.scale_ratio
        ).astype(STAT_DTYPE),
    )
    return fixed_point_params(new_state), new_state


def _check_matches(tree: Any, name: str, like: Any, like_name: str) -> None:
    """Raises ``ValueError`` naming both trees unless their structures/shapes agree."""
    same = jax.tree.structure(tree) == jax.tree.structure(like) and all(
        jnp.shape(x) == jnp.shape(y)
        for x, y in zip(jax.tree.leaves(tree), jax.tree.leaves(like), strict=True)
    )
    if not same:
        raise ValueError(
            f"fixed_point.update: {name} does not match {like_name}:\n"
            f"  {name}: {describe(tree)}\n  {like_name}: {describe(like)}"
        )


def _restrict_to(updates: Any, grads_at_anchor: Any) -> Any:
    """``grads_at_anchor`` on the leaves of ``updates``.

    Inside ``optax.multi_transform``/``masked`` the updates have a
    ``MaskedNode`` where another group owns the parameters; the gradient at the
    anchor may then be the full tree (the subtrees under a ``MaskedNode`` are
    dropped) or already masked.
    """
    updates_def = jax.tree.structure(updates, is_leaf=is_masked)
    try:
        subtrees = updates_def.flatten_up_to(grads_at_anchor)
    except ValueError:
        subtrees = None
    leaves = jax.tree.leaves(updates, is_leaf=is_masked)
    if subtrees is None or not all(
        is_masked(u) or (hasattr(g, "shape") and jnp.shape(g) == jnp.shape(u))
        for u, g in zip(leaves, subtrees, strict=True)
    ):
        raise ValueError(
            "fixed_point.update: grads_at_anchor must be g(state.anchor, ξ), with"
            " the structure and shapes of the gradients `updates`:\n"
            f"  grads_at_anchor: {describe(grads_at_anchor)}\n"
            f"  updates: {describe(updates)}"
        )
    return updates_def.unflatten(
        [u if is_masked(u) else g for u, g in zip(leaves, subtrees, strict=True)]
    )


def fixed_point(
    alpha0: jax.typing.ArrayLike = 0.2,
    *,
    alpha1: jax.typing.ArrayLike = 0.9,
    alpha2: jax.typing.ArrayLike = 0.5,
    initial_step_size: jax.typing.ArrayLike = 1.0,
    k0: jax.typing.ArrayLike = 3,
    kappa0: jax.typing.ArrayLike = 0.5,
    n_min: jax.typing.ArrayLike = 2,
    period_growth: jax.typing.ArrayLike = 1.5,
    scaling: Scaling = "max",
    hbar_floor: HbarFloor = "sq_norm",
    increment: Increment = "rel",
    eps: jax.typing.ArrayLike = 1e-12,
    min_step_size: jax.typing.ArrayLike = 1e-12,
) -> optax.GradientTransformationExtraArgs:
    r"""SGD with the fixed-point step-size estimate of Wawrzyński & Tanwani.

    Each update moves ``params`` to the next point θ* − βG computed from the
    state alone, so parameters changed between updates are overwritten. In
    ``optax.chain(transform, fixed_point())`` the earlier transforms change
    ``grads`` but not ``grads_at_anchor``: use
    :func:`~acerjax.optim.chain_at_anchor` for clipping or weight decay.

    Estimation periods of fixed step-size β start at an anchor θ*; per sample ξ
    the gradient is evaluated at θ and at θ* with the same ξ and summed:

    .. math::

      G = \sum_{i<n} g(\theta_{t+i}, \xi_{t+i}), \quad
      G^* = \sum_{i<n} g(\theta^*, \xi_{t+i}), \quad
      \theta_{t+n} = \theta^* - \beta G. \\
      \|G - G^*\|^2 > \kappa \max_{i \le n} \|G^*_i\|^2 \;\Rightarrow\;
      \beta \leftarrow \beta / 2,\; \theta \leftarrow \theta^* \\
      \text{period end: } \beta \leftarrow \beta\,(1 + \Delta / \bar h),\quad
      \Delta = \alpha_0 \|G^*\|^2 - \|G^* - G^* G^{*T} G/(\|G^*\|^2 + \epsilon)\|^2,
      \quad \theta^* \leftarrow \theta.

    ``update(grads, state, params, *, grads_at_anchor)`` takes ``grads`` =
    g(θ, ξ) at ``params`` and ``grads_at_anchor`` = g(``state.anchor``, ξ) for
    the same sample (:func:`~acerjax.optim.value_and_grads_at_anchor` computes
    both from a loss function). The returned updates move ``params`` to the algorithm's
    next point θ* − βG (computed from the state, so it does not depend on how
    ``params`` was produced; apart from rounding of ``params + updates``,
    :func:`fixed_point_params` gives it exactly). A change made to
    ``params`` between updates (a clamp, a projection) is therefore undone by
    the next update; there is no projection hook, because the instability
    test and the period ends compare G and G* along the unprojected path
    θ* − βG. Called outside ``jit``, ``update`` warns when ``params`` is not
    the point it returned last, and when at the start of a period (θ = θ*)
    ``grads`` and ``grads_at_anchor`` differ (an earlier transform of a plain
    ``optax.chain`` changed only ``grads``, or the two were computed for
    different samples); under ``jit`` nothing is checked. Choices marked
    [reconstructed] are rebuilt (``docs/fixed_point.md`` §2) where our copy
    of the paper is missing.

    Args:
      alpha0: α₀ > 0, level at which ‖G*−proj‖² is stabilised relative to
        ‖G*‖²; larger gives a larger β (paper: 0.2 actor, 0.3 critic).
      alpha1: α₁ ∈ (0, 1); h̄ ≥ ‖G*‖²/(1−α₁) caps one period's growth of β.
      alpha2: α₂ ∈ (0, 1], decay of the L/M, L'/M' statistics per period.
      initial_step_size: β₀ > 0 (the paper starts blindly at 1.0).
      k0: periods at the origin θ₀ that only collect data [reconstructed: 3].
      kappa0: tightening of the instability test during the first ``k0``
        periods [reconstructed: 0.5].
      n_min: shortest period that may end; must be ≥ 2 (a one-sample period
        has G ≡ G* and would always raise β) [added: 2].
      period_growth: a period also ends when n ≥ ``period_growth`` · n'.
      scaling: line 26 [reconstructed]: ``"max"`` h̄ := max(h̄, ‖G*‖²/(1−α₁))
        (literal; β drifts slowly, freezes when ‖G*‖² shrinks); ``"decay"``
        h̄ := max(α₁h̄, ‖G*‖²/(1−α₁)); ``"current"`` h̄ := ‖G*‖²/(1−α₁).
      hbar_floor: line 24 [reconstructed]: ``"sq_norm"`` h̄ := max(h̄, ‖G*‖²)
        or ``"scaled"`` h̄ := max(h̄, ‖G*‖²/(1−α₁)) before the increment.
      increment: line 25 [reconstructed]: ``"rel"`` β(1 + Δ/h̄) or ``"exp"``
        β·exp(Δ/h̄). A factor ≤ 0 (or NaN) is treated as an instability.
      eps: ε of eq. 16, relative to ‖G*‖².
      min_step_size: β never falls below this.

    Returns:
      An :class:`optax.GradientTransformationExtraArgs` whose state is a
      :class:`FixedPointState`.

    Example:
      >>> import jax, jax.numpy as jnp, optax
      >>> from acerjax.optim import fixed_point
      >>> curvature = jnp.array([1.0, 10.0])
      >>> grad = lambda p, x: curvature * (p - x)  # g(θ, ξ) of ½Σa(θ−ξ)²
      >>> opt = fixed_point()
      >>> params = jnp.array([1.0, 1.0])
      >>> state = opt.init(params)
      >>> for x in jax.random.normal(jax.random.key(0), (300, 2)) * 0.1:
      ...   updates, state = opt.update(
      ...       grad(params, x), state, params,
      ...       grads_at_anchor=grad(state.anchor, x))
      ...   params = optax.apply_updates(params, updates)
      >>> print(int(state.num_halvings), float(state.step_size) < 2 / 10)
      3 True

    References:
      Wawrzyński & Tanwani, `Autonomous reinforcement learning with experience
      replay <https://doi.org/10.1016/j.neunet.2012.11.007>`_, Neural Networks
      41 (2013) 156–167, Algorithm 3, eqs. 13, 15–17.
    """
    hp = FixedPointHyperParams(
        alpha0=alpha0,
        alpha1=alpha1,
        alpha2=alpha2,
        initial_step_size=initial_step_size,
        k0=k0,
        kappa0=kappa0,
        n_min=n_min,
        period_growth=period_growth,
        eps=eps,
        min_step_size=min_step_size,
        scaling=scaling,
        hbar_floor=hbar_floor,
        increment=increment,
    )
    check_hyperparams(hp)

    def init_fn(params):
        return fixed_point_init(params, hp)

    def update_fn(updates, state, params=None, *, grads_at_anchor=None, **extra):
        del extra
        if grads_at_anchor is None:
            raise TypeError(
                "fixed_point.update needs grads_at_anchor=g(state.anchor, ξ): the"
                " gradient estimate at the anchor θ* for the same sample ξ as"
                " `updates`, e.g. update(g, state, params,"
                " grads_at_anchor=grad_fn(state.anchor, batch));"
                " acerjax.optim.value_and_grads_at_anchor computes both, also"
                " inside optax.chain / multi_transform."
            )
        if params is None:
            raise ValueError(
                "fixed_point.update needs params (it returns next_point − params)."
            )
        grads_at_anchor = _restrict_to(updates, grads_at_anchor)
        _check_matches(updates, "updates", state.anchor, "state.anchor")
        warn_on_misuse(
            state, updates, grads_at_anchor, params, lambda: fixed_point_params(state)
        )
        next_params, state = fixed_point_step(state, updates, grads_at_anchor, hp)
        delta = jax.tree.map(
            lambda nxt, p: (nxt.astype(acc_dtype(p.dtype)) - p).astype(p.dtype),
            next_params,
            params,
        )
        return delta, state

    return optax.GradientTransformationExtraArgs(init_fn, update_fn)
