"""Step rules: how a replay step moves θ and ν once it has their gradients.

A replay step (:mod:`acerjax.acer.replay_step`) hands the actor's gradient g,
then the critic's (with the updated actor), to the learner's *step rule*, a
static frozen dataclass chosen by :attr:`acerjax.acer.AcerConfig.step_rule`:

* :class:`FixedPointRule` (default): the paper's two rules, chosen per
  learner by the leaf ``use_fixed_point``: the fixed-point module (Algorithm
  4, which also needs g* at the anchor θ*) or constant SGD θ − βg (Algorithm
  2). Both are computed and one is selected, so both kinds of learner share
  one vmapped program.
* :class:`OptaxRule`: an optax method from :data:`OPTAX_METHODS` with the
  learner's ``actor_step_size`` / ``critic_step_size`` leaf as its learning
  rate (a learning-rate grid is one vmapped program). No anchor: the replay
  step evaluates the networks at θ and ν only.
* :class:`OptaxMixtureRule`: several optax methods in one program, chosen per
  learner by the leaf ``rule_index`` (every method's update is computed and
  the learner's own selected).

The rule owns its state (``AgentState.actor_opt`` / ``critic_opt``); the
learner reads it only through the rule's methods (step-sizes for metrics,
the fault test, the parameters that act).
"""

from __future__ import annotations

import abc
import dataclasses
import types
from collections.abc import Callable, Mapping
from dataclasses import fields
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
from optax.tree_utils import tree_where

from acerjax.acer.faults import all_finite, no_nan
from acerjax.optim import fixed_point

# The rules read a learner's ``acerjax.acer.AcerHParams`` (defined in
# config.py, which imports this module) only through its attributes.
AcerHParams = Any

Transform = optax.GradientTransformation | optax.GradientTransformationExtraArgs


class StepRule(abc.ABC):
    """Base class of the step rules (subclasses are frozen dataclasses)."""

    @abc.abstractmethod
    def transforms(self, hparams: AcerHParams) -> tuple[Transform, Transform]:
        """``(actor_tx, critic_tx)`` for one learner's (maybe traced) leaves."""

    def validate(self, hparams: AcerHParams) -> None:
        """Check on the host the (batched) leaves only this rule reads (ValueError)."""
        del hparams

    @abc.abstractmethod
    def update(
        self,
        tx: Transform,
        params: Any,
        opt_state: Any,
        grads: Any,
        grads_at_anchor: Any,
        step_size: jax.Array,
        use_fixed_point: jax.Array,
    ) -> tuple[Any, Any]:
        """One step of one network: ``(new_params, new_opt_state)``."""

    def anchor(self, opt_state: Any) -> Any:
        """The anchor θ* (or ν*) where the rule needs g* for the same sample.

        None (the default): the rule has no anchor, and the replay step
        evaluates each network at the current point only.
        """
        del opt_state
        return None

    @abc.abstractmethod
    def step_sizes(
        self, actor_opt: Any, critic_opt: Any, hparams: AcerHParams
    ) -> tuple[jax.Array, jax.Array]:
        """``(β_θ, β_ν)`` to report as the learner's step-sizes."""

    @abc.abstractmethod
    def state_ok(self, opt_state: Any) -> jax.Array:
        """False iff the state is broken (the learner is then frozen)."""

    def halvings(self, opt_state: Any) -> jax.Array:
        """Instability halvings so far (int32; 0 for rules that never halve)."""
        del opt_state
        return jnp.int32(0)

    def acting_params(self, params: Any, opt_state: Any) -> Any:
        """The actor parameters that act (default: the current ones)."""
        del opt_state
        return params


@dataclasses.dataclass(frozen=True)
class FixedPointRule(StepRule):
    """The paper's rules: fixed point (Alg. 4) or constant SGD (Alg. 2) per learner.

    Math:
      ``use_fixed_point`` = 1: θ ← FP_LOOP(g*, g) (the fixed-point module);
      ``use_fixed_point`` = 0: θ ← θ − β g with β = ``actor_step_size``
      (``critic_step_size`` for ν), the fixed-point state left unchanged.

    The state is a :class:`acerjax.optim.FixedPointState` for every learner
    (constant learners carry one too, so all learners share one structure).

    References:
      Wawrzyński & Tanwani (2013), Algorithm 2 lines 4–10, Algorithm 4 lines
      2–3 and 6–12.
    """

    def transforms(self, hparams):
        actor, critic = hparams.actor_fixed_point, hparams.critic_fixed_point
        return _fixed_point_transform(actor), _fixed_point_transform(critic)

    def update(
        self, tx, params, opt_state, grads, grads_at_anchor, step_size, use_fixed_point
    ):
        updates, fp_state = tx.update(
            grads, opt_state, params, grads_at_anchor=grads_at_anchor
        )
        fp_params = optax.apply_updates(params, updates)
        sgd_params = jax.tree.map(
            lambda p, g: p - (step_size * g).astype(p.dtype), params, grads
        )
        return (
            tree_where(use_fixed_point, fp_params, sgd_params),
            tree_where(use_fixed_point, fp_state, opt_state),
        )

    def anchor(self, opt_state):
        return opt_state.anchor

    def step_sizes(self, actor_opt, critic_opt, hparams):
        use_fp = hparams.use_fixed_point
        return (
            jnp.where(use_fp, actor_opt.step_size, hparams.actor_step_size),
            jnp.where(use_fp, critic_opt.step_size, hparams.critic_step_size),
        )

    def state_ok(self, opt_state):
        # n′ = +inf before the first period end is legitimate: only the anchor
        # and β must be finite; nothing may be NaN.
        return all_finite((opt_state.anchor, opt_state.step_size)) & no_nan(opt_state)

    def halvings(self, opt_state):
        return opt_state.num_halvings


def _fixed_point_transform(hp: Any) -> Transform:
    """:func:`acerjax.optim.fixed_point` with a ``FixedPointHyperParams``' fields."""
    return fixed_point(**{f.name: getattr(hp, f.name) for f in fields(hp)})


class OptaxMethod(NamedTuple):
    """One entry of :data:`OPTAX_METHODS`.

    Attributes:
      make: ``make(learning_rate) -> GradientTransformation``; the learning
        rate is the learner's step-size leaf (a traced scalar under ``vmap``).
      default_learning_rate: optax's default learning rate for the method, the
        value to use for a learning-rate-free method; None where optax has
        none (the method needs a grid).
      eval_params: ``eval_params(state, params)``, the parameters the method
        recommends for evaluation (they act); None: the current parameters.
    """

    make: Callable[[Any], Transform]
    default_learning_rate: float | None
    eval_params: Callable[[Any, Any], Any] | None = None


_SCHEDULE_FREE_EVAL = optax.contrib.schedule_free_eval_params

OPTAX_METHODS: Mapping[str, OptaxMethod] = types.MappingProxyType(
    {
        "sgd": OptaxMethod(optax.sgd, None),
        "adam": OptaxMethod(optax.adam, None),
        # Learning-rate free: the learning rate is a multiplier, 1 by default.
        "prodigy": OptaxMethod(optax.contrib.prodigy, 1.0),
        "dog": OptaxMethod(optax.contrib.dog, 1.0),
        # Mechanic learns the scale of its base optimizer's steps; its docs use
        # base learning rate 1.
        "mechanize_sgd": OptaxMethod(
            lambda lr: optax.contrib.mechanize(optax.sgd(lr)), 1.0
        ),
        # Schedule-free: y (gradients) differs from x (evaluation), which acts.
        "schedule_free_sgd": OptaxMethod(
            optax.contrib.schedule_free_sgd, 1.0, _SCHEDULE_FREE_EVAL
        ),
        "schedule_free_adamw": OptaxMethod(
            optax.contrib.schedule_free_adamw, 0.0025, _SCHEDULE_FREE_EVAL
        ),
    }
)
"""Named optax methods an :class:`OptaxRule` can use (read-only)."""


class _OptaxStep(StepRule):
    """What the optax-based rules share: θ ← θ + u, lr leaves as step-sizes."""

    def update(
        self, tx, params, opt_state, grads, grads_at_anchor, step_size, use_fixed_point
    ):
        del grads_at_anchor, step_size, use_fixed_point
        updates, opt_state = tx.update(grads, opt_state, params)
        return optax.apply_updates(params, updates), opt_state

    def step_sizes(self, actor_opt, critic_opt, hparams):
        del actor_opt, critic_opt
        return (
            jnp.asarray(hparams.actor_step_size),
            jnp.asarray(hparams.critic_step_size),
        )

    def state_ok(self, opt_state):
        return all_finite(opt_state)


@dataclasses.dataclass(frozen=True)
class OptaxRule(_OptaxStep):
    """An optax transform per network, learning rate = the learner's step-size leaf.

    Math:
      (u, s) ← tx.update(g, s, θ), θ ← θ + u, with
      tx = ``OPTAX_METHODS[name].make(actor_step_size)`` for the actor and
      ``make(critic_step_size)`` for the critic; g as in Algorithm 2.
      ``use_fixed_point`` and the fixed-point hyperparameters are ignored.

    The learner reports the learning-rate leaves as its step-sizes, zero
    halvings, and, for schedule-free methods, acts with the evaluation
    parameters x while the gradients are taken at the iterate y.

    Attributes:
      name: a key of :data:`OPTAX_METHODS`.

    Example:
      >>> from acerjax.acer import AcerHParams
      >>> actor_tx, critic_tx = OptaxRule("adam").transforms(AcerHParams())
      >>> OptaxRule("adamw")
      Traceback (most recent call last):
      ...
      ValueError: step_rule: unknown optax method 'adamw'; one of ('sgd', ...

    References:
      Kingma & Ba (2015) (adam); Mishchenko & Defazio (2023) (prodigy); Ivgi
      et al. (2023) (dog); Cutkosky et al. (2023) (mechanic); Defazio et al.
      (2024) (schedule-free).
    """

    name: str

    def __post_init__(self):
        if not isinstance(self.name, str) or self.name not in OPTAX_METHODS:
            raise ValueError(
                f"step_rule: unknown optax method {self.name!r};"
                f" one of {tuple(OPTAX_METHODS)}"
            )

    @property
    def method(self) -> OptaxMethod:
        return OPTAX_METHODS[self.name]

    def transforms(self, hparams):
        return (
            self.method.make(hparams.actor_step_size),
            self.method.make(hparams.critic_step_size),
        )

    def acting_params(self, params, opt_state):
        if self.method.eval_params is None:
            return params
        return self.method.eval_params(opt_state, params)


class MixtureState(NamedTuple):
    """State of :func:`optax_mixture`: the chosen method and every method's state.

    Attributes:
      index: int32 scalar, the method this learner uses.
      states: one state per method; only ``states[index]`` ever changes.
    """

    index: jax.Array
    states: tuple[Any, ...]


def optax_mixture(
    transforms: tuple[Transform, ...], index: Any
) -> optax.GradientTransformation:
    """One of ``transforms``, chosen by ``index`` (traced), as one transform.

    ``update`` runs every transform and keeps method ``index``'s updates and
    state; the other states stay at their ``init`` values, so a method that
    would diverge on this learner's gradients never leaves a NaN behind
    (``jnp.where`` selects, it does not mix).

    ``transforms`` are built for this learner; ``index`` is an integer
    (float32 leaves are rounded). The state is a :class:`MixtureState`.
    """

    def init(params):
        chosen = jnp.asarray(jnp.round(jnp.asarray(index)), jnp.int32)
        return MixtureState(chosen, tuple(tx.init(params) for tx in transforms))

    def update(updates, state, params=None):
        outs = [
            tx.update(updates, s, params)
            for tx, s in zip(transforms, state.states, strict=True)
        ]
        chosen = [state.index == k for k in range(len(transforms))]
        new_updates = outs[0][0]
        for pick, (u, _) in zip(chosen[1:], outs[1:], strict=True):
            new_updates = tree_where(pick, u, new_updates)
        states = tuple(
            tree_where(pick, new, old)
            for pick, (_, new), old in zip(chosen, outs, state.states, strict=True)
        )
        return new_updates, MixtureState(state.index, states)

    return optax.GradientTransformation(init, update)


@dataclasses.dataclass(frozen=True)
class OptaxMixtureRule(_OptaxStep):
    """Several :data:`OPTAX_METHODS` in one program, one per learner.

    Math:
      as :class:`OptaxRule` with method ``names[rule_index]``, where
      ``rule_index`` is the learner's numeric leaf
      (:class:`acerjax.acer.AcerHParams`). Learning rate: the learner's
      ``actor_step_size`` / ``critic_step_size`` (each learner sets its
      method's value).

    Every learner carries every method's state and computes every method's
    update; only its own is applied. A learner of method k computes exactly
    what :class:`OptaxRule` ``(names[k])`` computes
    (``tests/acer/test_acer_step_rules.py`` checks this bit for bit).

    Attributes:
      names: the methods, keys of :data:`OPTAX_METHODS`, no repeats.

    Example:
      >>> OptaxMixtureRule(("adam", "adam"))
      Traceback (most recent call last):
      ...
      ValueError: step_rule: OptaxMixtureRule names repeat: ('adam', 'adam')
    """

    names: tuple[str, ...]

    def __post_init__(self):
        if not isinstance(self.names, tuple) or not self.names:
            raise ValueError(
                f"step_rule: OptaxMixtureRule needs a non-empty tuple of names,"
                f" got {self.names!r}"
            )
        for name in self.names:
            OptaxRule(name)  # validates the name
        if len(set(self.names)) != len(self.names):
            raise ValueError(f"step_rule: OptaxMixtureRule names repeat: {self.names}")

    def validate(self, hparams):
        index = np.asarray(hparams.rule_index, np.float64)
        if np.any(index != np.round(index)) or np.any(index < 0):
            raise ValueError(
                f"rule_index must be an integer >= 0, got {hparams.rule_index}"
            )
        if np.any(index >= len(self.names)):
            raise ValueError(
                f"rule_index must be < {len(self.names)} (the step rule's methods"
                f" {self.names}), got {hparams.rule_index}"
            )

    def transforms(self, hparams):
        def mixture(learning_rate):
            txs = tuple(OPTAX_METHODS[n].make(learning_rate) for n in self.names)
            return optax_mixture(txs, hparams.rule_index)

        return mixture(hparams.actor_step_size), mixture(hparams.critic_step_size)

    def acting_params(self, params, opt_state):
        acting = params
        for k, name in enumerate(self.names):
            eval_params = OPTAX_METHODS[name].eval_params
            if eval_params is not None:
                candidate = eval_params(opt_state.states[k], params)
                acting = tree_where(opt_state.index == k, candidate, acting)
        return acting


DEFAULT_STEP_RULE = FixedPointRule()
