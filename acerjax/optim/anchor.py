r"""Both gradients of the fixed-point method from one loss function.

:func:`~acerjax.optim.fixed_point` needs, per sample ξ, the gradient at the
current point θ and at the anchor θ* (``FixedPointState.anchor``) for the same
ξ. Inside ``optax.chain``, ``optax.inject_hyperparams`` or
``optax.multi_transform`` the anchor sits somewhere in a nested optimizer state;
:func:`anchor_params` finds it and :func:`value_and_grads_at_anchor` evaluates
the loss's gradient at both points (two calls, or one ``vmap``-ed call).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import optax

from acerjax.optim._tree import describe, is_masked
from acerjax.optim.fixed_point import FixedPointState


def fixed_point_states(opt_state: Any) -> list[tuple[str, FixedPointState]]:
    """Every :class:`FixedPointState` inside ``opt_state``, with its path.

    Args:
      opt_state: any optimizer state (a ``fixed_point`` state, or one of
        ``optax.chain`` / ``inject_hyperparams`` / ``multi_transform`` /
        ``masked`` holding one or more).

    Returns:
      ``[(path, state)]`` in tree order; ``path`` is
      ``jax.tree_util.keystr`` of the location (e.g. ``"[1]"`` in a chain).
    """
    found = optax.tree_utils.tree_get_all_with_path(
        opt_state,
        "FixedPointState",
        filtering=lambda _, value: isinstance(value, FixedPointState),
    )
    return [(jax.tree_util.keystr(path), state) for path, state in found]


def anchor_params(opt_state: Any, params: Any) -> Any:
    """The anchor θ* as a full parameter tree, found inside ``opt_state``.

    Every parameter leaf optimized by a ``fixed_point`` transform is replaced by
    that transform's anchor; leaves no fixed-point state covers (e.g. a group of
    ``multi_transform`` trained by Adam) keep their value in ``params``. With
    one fixed-point module per group, the result is the joint anchor
    (θ*_actor, θ*_critic, ...).

    Args:
      opt_state: optimizer state holding one or more
        :class:`~acerjax.optim.FixedPointState`.
      params: the current parameters θ, a pytree.

    Returns:
      A pytree with the structure, shapes and dtypes of ``params``.

    Raises:
      ValueError: ``opt_state`` holds no ``FixedPointState``, an anchor does not
        match ``params`` (both structures are named), or two fixed-point states
        cover the same parameter.
    """
    found = fixed_point_states(opt_state)
    if not found:
        raise ValueError(
            "opt_state holds no FixedPointState: build the optimizer with"
            " acerjax.fixed_point (alone or inside optax.chain /"
            " inject_hyperparams / multi_transform)."
        )
    params_def = jax.tree.structure(params)
    leaf_ids = jax.tree.unflatten(params_def, range(params_def.num_leaves))
    anchor = jax.tree.leaves(params)
    owner: dict[int, str] = {}
    for path, state in found:
        # The anchor is a prefix of params: a MaskedNode stands for a subtree
        # that another group of multi_transform owns.
        anchor_def = jax.tree.structure(state.anchor, is_leaf=is_masked)
        leaves = jax.tree.leaves(state.anchor, is_leaf=is_masked)
        try:
            ids = anchor_def.flatten_up_to(leaf_ids)
        except (ValueError, TypeError):
            ids = [None] * len(leaves)
        for a, i in zip(leaves, ids, strict=True):
            if is_masked(a):
                continue
            if not isinstance(i, int) or jnp.shape(a) != jnp.shape(anchor[i]):
                raise ValueError(
                    f"the anchor of the FixedPointState at opt_state{path} does"
                    f" not match params:\n  anchor: {describe(state.anchor)}\n"
                    f"  params: {describe(params)}"
                )
            if i in owner:
                where = jax.tree_util.tree_flatten_with_path(params)[0][i][0]
                raise ValueError(
                    f"params{jax.tree_util.keystr(where)} has two fixed-point"
                    f" states (at opt_state{owner[i]} and opt_state{path}); give"
                    " each parameter one fixed_point transform."
                )
            owner[i] = path
            anchor[i] = a
    return jax.tree.unflatten(params_def, anchor)


def value_and_grads_at_anchor(
    loss_fn: Callable[..., Any],
    params: Any,
    opt_state: Any,
    *batch: Any,
    has_aux: bool = False,
    vmap: bool = False,
) -> tuple[Any, Any, Any]:
    r"""``loss_fn(params, *batch)``, its gradient at θ and at the anchor θ*.

    .. math::

      g = \nabla_\theta \ell(\theta, \xi), \qquad
      g^* = \nabla_\theta \ell(\theta^*, \xi)

    for the same ``batch`` ξ: two calls of ``jax.value_and_grad``, or with
    ``vmap=True`` one ``jax.vmap`` of it over the stacked pair ``[θ, θ*]``
    (one batched forward and backward: fewer, larger kernels, for steps bound
    by kernel launches; on a 2-core CPU it was no faster, see
    ``docs/supervised_fixed_point.md``).

    Args:
      loss_fn: ``loss_fn(params, *batch) -> scalar`` (or ``(scalar, aux)``
        with ``has_aux``).
      params: the current parameters θ, a pytree.
      opt_state: the optimizer's state; the anchor is found by
        :func:`anchor_params`.
      *batch: the sample ξ, passed unchanged to both evaluations.
      has_aux: as in ``jax.value_and_grad``.
      vmap: evaluate both points in one vmapped call.

    Returns:
      ``(value, grads, grads_at_anchor)``: the loss at θ (``(loss, aux)`` with
      ``has_aux``), g(θ, ξ) and g(θ*, ξ), both with the structure of ``params``.

    Example:
      >>> import jax, jax.numpy as jnp, optax
      >>> from acerjax.optim import fixed_point, value_and_grads_at_anchor
      >>> loss = lambda p, x: 0.5 * jnp.sum((p["w"] - x) ** 2)
      >>> opt = optax.chain(optax.clip_by_global_norm(1.0), fixed_point())
      >>> params = {"w": jnp.ones(3)}
      >>> state = opt.init(params)
      >>> for x in jnp.linspace(-1.0, 1.0, 30).reshape(10, 3):
      ...   value, g, g_anchor = value_and_grads_at_anchor(loss, params, state, x)
      ...   updates, state = opt.update(g, state, params, grads_at_anchor=g_anchor)
      ...   params = optax.apply_updates(params, updates)
      >>> print(float(state[1].step_size) < 1.0)
      True
    """
    anchor = anchor_params(opt_state, params)
    return value_and_grad_pair(
        loss_fn, params, anchor, *batch, has_aux=has_aux, vmap=vmap
    )


def value_and_grad_pair(
    loss_fn: Callable[..., Any],
    params: Any,
    anchor: Any,
    *batch: Any,
    has_aux: bool = False,
    vmap: bool = False,
) -> tuple[Any, Any, Any]:
    """:func:`value_and_grads_at_anchor` with the anchor given, not looked up.

    Returns ``(value at params, grads at params, grads at anchor)``.
    """
    value_and_grad = jax.value_and_grad(loss_fn, has_aux=has_aux)
    if not vmap:
        value, grads = value_and_grad(params, *batch)
        _, grads_at_anchor = value_and_grad(anchor, *batch)
        return value, grads, grads_at_anchor
    pair = jax.tree.map(lambda p, a: jnp.stack([p, a]), params, anchor)
    in_axes = (0,) + (None,) * len(batch)
    values, grads = jax.vmap(value_and_grad, in_axes=in_axes)(pair, *batch)
    first = lambda tree: jax.tree.map(lambda x: x[0], tree)
    second = lambda tree: jax.tree.map(lambda x: x[1], tree)
    return first(values), first(grads), second(grads)


def chain_at_anchor(
    *transforms: optax.GradientTransformation,
) -> optax.GradientTransformationExtraArgs:
    r"""``optax.chain`` whose transforms before the last act on both gradients.

    ``optax.chain`` hands every transform the same extra arguments, so in
    ``optax.chain(optax.clip_by_global_norm(1.0), fixed_point())`` the clip
    changes g(θ, ξ) but not g(θ*, ξ): the two no longer estimate the same
    thing, ‖G − G*‖² grows while the clip is active and the fixed point halves
    β again and again. Here each transform before the last is applied to
    ``updates`` with ``params`` = θ and to ``grads_at_anchor`` with ``params`` =
    θ* (the anchor, from the last transform's state), each clipped by its own
    norm: the transformed gradient is the estimator whose step-size is
    estimated. The last (``fixed_point``, or a ``multi_transform`` of them)
    gets both.

    Weight decay: ``chain_at_anchor(optax.add_decayed_weights(λ),
    fixed_point())`` hands the fixed point g + λθ and g* + λθ*, the two
    gradients of ℓ(θ, ξ) + ½λ‖θ‖² (the same as adding that term to the loss
    given to :func:`value_and_grads_at_anchor`); β is then estimated for the
    regularised loss. Put the decay before ``fixed_point``, not after: the
    fixed point returns the step to its next point θ* − βG, and anything added
    after it is undone at the next update.

    Args:
      *transforms: transforms before the last hold no arrays in their state
        (``clip_by_global_norm``, ``clip``, ``scale``, ``add_decayed_weights``,
        ``masked`` of these, ``keep_params_nonnegative``,
        ``scale_by_trust_ratio``, ...); the last takes ``grads_at_anchor``.

    Returns:
      An ``optax.GradientTransformationExtraArgs`` whose state is the tuple of
      the transforms' states, as ``optax.chain``'s (``state[-1]`` is the
      fixed point's).

    Example:
      >>> import jax.numpy as jnp, optax
      >>> from acerjax.optim import chain_at_anchor, fixed_point
      >>> opt = chain_at_anchor(optax.clip_by_global_norm(1.0), fixed_point())
      >>> params = jnp.zeros(2)
      >>> state = opt.init(params)
      >>> g = jnp.array([3.0, 4.0])
      >>> _, state = opt.update(g, state, params, grads_at_anchor=2 * g)
      >>> print(state[1].grad_sum, state[1].anchor_grad_sum)
      [0.6 0.8] [0.6 0.8]
    """
    if not transforms:
        raise ValueError("chain_at_anchor needs at least one transform")
    transforms = tuple(optax.with_extra_args_support(t) for t in transforms)
    *pre, last = transforms

    def init_fn(params):
        states = tuple(t.init(params) for t in transforms)
        for i, state in enumerate(states[:-1]):
            if jax.tree.leaves(state):
                raise ValueError(
                    f"chain_at_anchor: transform {i} has a state with arrays"
                    f" ({type(state).__name__}); only the last transform may"
                    " keep state, the earlier ones run on both gradients"
                )
        return states

    def update_fn(updates, state, params=None, *, grads_at_anchor=None, **extra):
        if grads_at_anchor is None:
            raise TypeError(
                "chain_at_anchor(...).update needs grads_at_anchor=g(θ*, ξ), the"
                " gradient at the fixed point's anchor for the same sample"
            )
        if params is None:
            raise ValueError(
                "chain_at_anchor(...).update needs params (θ for the side of"
                " `updates`; the anchor θ* is taken from the fixed point's state)"
            )
        # g* was taken at θ* (the anchor held by the last state before this
        # update): a transform that reads params (weight decay) must see θ*
        # there, as it sees θ on the side of g.
        anchor = anchor_params(state[-1], params) if pre else None
        new_state = []
        for t, s in zip(pre, state[:-1], strict=True):
            updates, new_s = t.update(updates, s, params, **extra)
            grads_at_anchor, _ = t.update(grads_at_anchor, s, anchor, **extra)
            new_state.append(new_s)
        updates, new_s = last.update(
            updates, state[-1], params, grads_at_anchor=grads_at_anchor, **extra
        )
        return updates, (*new_state, new_s)

    return optax.GradientTransformationExtraArgs(init_fn, update_fn)
