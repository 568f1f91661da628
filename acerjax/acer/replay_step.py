"""One ACER replay step: actor then critic, constant (Alg. 2) or fixed point (Alg. 4).

A replay step draws one database index i and one K ~ Geom(ρ) and, with that
same (i, K), forms

    actor:  g  = −φ̂ᵢ(θ, ν)  + ∇l(sᵢ, θ),     g* = −φ̂ᵢ(θ*, ν) + ∇l(sᵢ, θ*)
    critic: g  = −ψ̂ᵢ(θ', ν),                 g* = −ψ̂ᵢ(θ', ν*)

where θ' is the actor after its update (actor first, Algorithm 4), θ* and ν*
the anchors of the two fixed-point modules, φ̂ = ∇ ln π(aᵢ; sᵢ, ·) z and
ψ̂ = ∇V̄(sᵢ; ·) z (eqs. 8, 9). A fixed-point learner hands (g, g*) to its
``acerjax.optim.fixed_point`` module; a constant learner takes θ − β g and
ignores g*. With the default step rule (:class:`~acerjax.acer.step_rules.
FixedPointRule`) that choice is a numeric leaf per learner
(``use_fixed_point``): both updates are computed and one is selected with
``jnp.where``, so fixed-point and constant learners share one vmapped
program. An :class:`~acerjax.acer.step_rules.OptaxRule` (Adam, prodigy, …)
needs no anchor: each network is evaluated at θ alone and g goes to the optax
method.

Kernel budget (the GPU runs this launch-bound): one gather for the window;
the actor at (θ, θ*) in one batched forward ``[2, W, A]``; the critic at
(ν, ν*) on ``[2, 2W]`` states (s and s′ of the window) in one forward, shared
by the actor's estimate (ν part) and the critic's two estimates; one actor
forward at θ' for the critic's importance ratios. The gradients need only the
sampled tuple (z is a constant). ``gradient_from="sample"`` takes them from a
VJP of a one-state forward at the pair of points (least arithmetic: two tiny
forwards more, but no backward over the window — best on a CPU);
``"window"`` from the VJP of the window forwards above with the cotangent on
row 0 (W× the backward arithmetic, which a GPU does not notice, and two
forwards' kernels fewer); ``"explicit"`` (flat parameters) from the
perceptron's own backward at row 0, fed by the hidden units the window
forwards kept (:mod:`acerjax.acer.perceptron`): no extra forward and a
one-state backward, a few fused outer products written straight into the
flat gradient.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import optax
from flax import struct

from acerjax.acer.config import AcerHParams, FixedPointSettings
from acerjax.acer.estimators import coefficient_from_log_ratios, truncation_from_bits
from acerjax.acer.faults import tree_where
from acerjax.acer.networks import AcerNetworks
from acerjax.acer.perceptron import CONTRACTIONS
from acerjax.acer.policies import Policy
from acerjax.acer.replay import ReplayBuffer, offset_from_bits, read_window
from acerjax.acer.step_rules import DEFAULT_STEP_RULE, StepRule


@struct.dataclass
class AgentState:
    """Parameters and step-rule states of one learner.

    Attributes:
      actor_params: θ, the current actor (the one that acts, unless the step
        rule says otherwise: ``StepRule.acting_params``).
      critic_params: ν, the current critic.
      actor_opt: the actor's step-rule state: for the default
        :class:`acerjax.acer.step_rules.FixedPointRule` a
        :class:`acerjax.optim.FixedPointState` (anchor θ*, step-size β_θ, …);
        for an ``OptaxRule`` that optax method's state.
      critic_opt: the critic's step-rule state (anchor ν*, β_ν, … by default).
    """

    actor_params: Any
    critic_params: Any
    actor_opt: Any
    critic_opt: Any


@struct.dataclass
class ReplayInfo:
    """Diagnostics of one replay step (scalars per learner).

    Attributes:
      offset: the sampled logical index i.
      truncation: the drawn K (clipped at K_max).
      actor_coefficient: z at (θ, ν) of the actor's estimate.
      critic_coefficient: z at (θ', ν) of the critic's estimate.
      active: whether the step was applied.
    """

    offset: jax.Array
    truncation: jax.Array
    actor_coefficient: jax.Array
    critic_coefficient: jax.Array
    active: jax.Array


def make_optimizers(
    hparams: AcerHParams,
    settings: FixedPointSettings,
    rule: StepRule = DEFAULT_STEP_RULE,
) -> tuple[optax.GradientTransformation, optax.GradientTransformation]:
    """The actor's and the critic's transforms of ``rule``.

    By default the two fixed-point modules (Algorithm 4, lines 2–3); for an
    ``OptaxRule`` its optax method with learning rate ``actor_step_size`` /
    ``critic_step_size``.

    Args:
      hparams: leaves α₀ (actor, critic), α₁, α₂, κ₀, β₀, step-sizes (may be
        traced).
      settings: static fixed-point options (h̄ rule, k₀, n_min, …).
      rule: the step rule (:mod:`acerjax.acer.step_rules`).

    Returns:
      ``(actor_tx, critic_tx)``.

    References:
      Wawrzyński & Tanwani (2013), Algorithm 4; spec §2–3.
    """
    return rule.transforms(hparams, settings)


def agent_init(
    networks: AcerNetworks,
    key: jax.Array,
    hparams: AcerHParams,
    settings: FixedPointSettings,
    rule: StepRule = DEFAULT_STEP_RULE,
) -> AgentState:
    """Random θ₀, ν₀ and the step rule's states at them.

    By default FP_INITIALIZE(θ₀), FP_INITIALIZE(ν₀); constant learners carry
    the fixed-point states too (so all learners share one state structure)
    but never change them. An ``OptaxRule`` gives ``tx.init(θ₀)``,
    ``tx.init(ν₀)``.
    """
    actor_params, critic_params = networks.init(key)
    actor_tx, critic_tx = make_optimizers(hparams, settings, rule)
    return AgentState(
        actor_params=actor_params,
        critic_params=critic_params,
        actor_opt=actor_tx.init(actor_params),
        critic_opt=critic_tx.init(critic_params),
    )


def current_step_sizes(
    agent: AgentState, hparams: AcerHParams, rule: StepRule = DEFAULT_STEP_RULE
) -> tuple[jax.Array, jax.Array]:
    """``(β_θ, β_ν)`` in use, for metrics.

    Default rule: the fixed-point estimates or the constants (per
    ``use_fixed_point``). ``OptaxRule``: the learning-rate leaves
    ``actor_step_size`` / ``critic_step_size`` (the factor the optax method
    was built with, not its internal adaptive step).
    """
    return rule.step_sizes(agent.actor_opt, agent.critic_opt, hparams)


def replay_bits(key: jax.Array, num_steps: int | None = None) -> jax.Array:
    """The random bits of one replay step, ``uint32[2]`` (or ``[num_steps, 2]``).

    Row ``[index bits, K bits]`` (:func:`acerjax.acer.replay.offset_from_bits`,
    :func:`acerjax.acer.estimators.truncation_from_bits`). The learner draws
    the bits of all ``comp_steps`` replay steps of an environment step with
    one call: one random-number kernel instead of several per replay step,
    which on a GPU are sequential launches.
    """
    shape = (2,) if num_steps is None else (num_steps, 2)
    return jax.random.bits(key, shape, jnp.uint32)


def _pair(a: Any, b: Any) -> Any:
    """Stack two pytrees of one structure along a new leading axis ``[2]``.

    Written as a select on the new axis rather than ``jnp.stack``: the same
    values, but elementwise, so XLA fuses it into the forward that reads the
    pair, where a stack is a concatenation kernel of its own.
    """

    def pair(x, y):
        first = jnp.arange(2).reshape((2,) + (1,) * jnp.ndim(x)) == 0
        return jnp.where(first, x, y)

    return jax.tree.map(pair, a, b)


def _unpair(tree: Any) -> tuple[Any, Any]:
    return jax.tree.map(lambda x: x[0], tree), jax.tree.map(lambda x: x[1], tree)


def _apply_rule(rule, tx, params, opt_state, grads, grads_at_anchor, step_size, use_fp):
    """``rule``'s step: by default fixed point or θ − βg, selected by ``use_fp``."""
    return rule.update(tx, params, opt_state, grads, grads_at_anchor, step_size, use_fp)


@dataclasses.dataclass(frozen=True)
class ReplayStepSpec:
    """Static ingredients of a replay step.

    Attributes:
      networks: actor and critic.
      policy: the actor's distribution.
      k_max: K is clipped here; the window holds ``k_max + 1`` tuples.
      fixed_point: static fixed-point options.
      gradient_from: ``"sample"`` (VJP of a one-state forward at sᵢ),
        ``"window"`` (VJP of the window forward, cotangent on row 0) or
        ``"explicit"`` (the perceptron's backward at row 0 from the window
        forward's hidden units, :mod:`acerjax.acer.perceptron`; flat
        parameters only); see :class:`acerjax.acer.AcerConfig`.
      step_rule: how θ and ν move given g (and g* if the rule has an
        anchor); :mod:`acerjax.acer.step_rules`.
      contraction: the explicit perceptron's layers as matmuls (``"dot"``)
        or as summed broadcast products (``"reduce"``); ``"explicit"`` only.
    """

    networks: AcerNetworks
    policy: Policy
    k_max: int
    fixed_point: FixedPointSettings
    gradient_from: str = "sample"
    step_rule: StepRule = DEFAULT_STEP_RULE
    contraction: str = "dot"

    def __post_init__(self):
        if self.gradient_from not in ("sample", "window", "explicit"):
            raise ValueError(
                "gradient_from must be 'sample', 'window' or 'explicit',"
                f" got {self.gradient_from!r}"
            )
        if self.gradient_from == "explicit" and not self.networks.flat_params:
            raise ValueError("gradient_from='explicit' needs flat parameters")
        if self.contraction not in CONTRACTIONS:
            raise ValueError(
                f"contraction must be one of {CONTRACTIONS}, got {self.contraction!r}"
            )
        if not isinstance(self.step_rule, StepRule):
            raise ValueError(f"step_rule must be a StepRule, got {self.step_rule!r}")


def make_replay_step(
    spec: ReplayStepSpec,
) -> Callable[
    [AgentState, ReplayBuffer, jax.Array, jax.Array, AcerHParams],
    tuple[AgentState, ReplayInfo],
]:
    """Build ``replay_step(agent, buffer, bits, active, hparams) -> (agent, info)``.

    Math (one step, same i and K for all four estimates):
      θ ← FP_LOOP(g*, g) or θ − β_θ g,  g = −∇ ln π(aᵢ; sᵢ, θ) z(θ, ν) + ∇l(sᵢ, θ)
      ν ← FP_LOOP(g*, g) or ν − β_ν g,  g = −∇V̄(sᵢ; ν) z(θ', ν)
      with z the randomised truncated coefficient (eqs. 8, 9).

    Args:
      spec: static networks, policy, K_max, fixed-point options.

    Returns:
      ``replay_step``; for one learner (unbatched): ``agent`` an
      :class:`AgentState`, ``buffer`` its database, ``bits`` its random
      bits ``uint32[2]`` (:func:`replay_bits`: index i, then K),
      ``active`` a bool scalar (False ⇒ the agent is returned bit-identical),
      ``hparams`` scalar leaves. ``vmap`` it for a batch of learners.

    Example (as ``tests/acer/test_acer_replay_step.py`` runs it)::

      step = jax.jit(make_replay_step(spec))
      agent, info = step(agent, buffer, replay_bits(key), jnp.bool_(True), hparams)

    References:
      Wawrzyński & Tanwani (2013), Algorithm 2 lines 4–10, Algorithm 4 lines
      6–12, eqs. (8), (9).
    """
    nets, policy = spec.networks, spec.policy
    window_length = spec.k_max + 1
    rule = spec.step_rule
    # Points per network: (θ, θ*) for an anchored rule, θ alone otherwise
    # (static: an anchor-free rule's replay step skips the anchor's forwards
    # and backwards).
    num_points = 2 if rule.has_anchor else 1

    def points(params, opt_state):
        """``[num_points, ...]``: the current point, then the anchor if any."""
        if rule.has_anchor:
            return _pair(params, rule.anchor(opt_state))
        return jax.tree.map(lambda x: x[None], params)

    def split_points(grads):
        """``(g, g*)`` from ``[num_points, ...]`` gradients (g* None if no anchor)."""
        if rule.has_anchor:
            return _unpair(grads)
        return jax.tree.map(lambda x: x[0], grads), None

    explicit = spec.gradient_from == "explicit"
    if explicit:
        actor_net, critic_net = nets.perceptrons(spec.contraction)

    def replay_step(agent, buffer, bits, active, hparams):
        offset = offset_from_bits(buffer, bits[0])
        truncation = truncation_from_bits(bits[1], hparams.rho, spec.k_max)
        window = read_window(buffer, offset, window_length)
        tr = window.transition
        pp = hparams.policy_params()
        w = window_length
        actor_tx, critic_tx = make_optimizers(hparams, spec.fixed_point, rule)

        def coefficient(values, next_values, log_ratios):
            return coefficient_from_log_ratios(
                tr.reward,
                values,
                next_values,
                log_ratios,
                tr.terminated,
                window.ended,
                truncation,
                gamma=hparams.gamma,
                alpha=hparams.alpha,
                b=hparams.b,
            )

        from_window = spec.gradient_from == "window"
        # Cotangent that puts a weight on row 0 (the sampled tuple) only.
        first_row = jnp.zeros((w,), jnp.float32).at[0].set(1.0)

        # --- critic at (ν, ν*) on [s; s′] of the window: one batched forward
        # [2, 2W], shared by the actor's estimate (ν part) and the critic's.
        states = jnp.concatenate([tr.obs, tr.next_obs], axis=0)  # [2W, O]
        # The actor reads the same rows from ``states``: one materialised copy
        # of the window's observations instead of two (a GPU kernel fewer).
        # The barrier keeps XLA from folding the slice back into tr.obs.
        states = jax.lax.optimization_barrier(states)
        obs = states[:w]  # [W, O], = tr.obs
        critic_pair = points(agent.critic_params, agent.critic_opt)

        def critic_window(q):
            return jax.vmap(nets.critic_apply, in_axes=(0, None))(q, states)

        if explicit:
            critic_hidden, values = critic_net.forward(critic_pair, states)
            values = values[..., 0]  # [2, 2W]; hidden units [2, 2W, N_C]
        elif from_window:
            values, critic_window_vjp = jax.vjp(critic_window, critic_pair)
        else:
            values = critic_window(critic_pair)  # [2, 2W]

        # --- actor at (θ, θ*) on the window: one batched forward [2, W, A].
        actor_pair = points(agent.actor_params, agent.actor_opt)

        def actor_window(p):
            mu = jax.vmap(nets.actor_apply, in_axes=(0, None))(p, tr.obs)
            log_probs = jax.vmap(lambda m: policy.log_prob(m, tr.action, pp))(mu)
            penalty = jax.vmap(lambda m: policy.penalty(m[0], pp))(mu)
            return log_probs, penalty  # [2, W], [2] (penalty at sᵢ)

        if explicit:
            actor_hidden, mu = actor_net.forward(actor_pair, obs)  # [2, W, ·]
            log_probs = jax.vmap(lambda m: policy.log_prob(m, tr.action, pp))(mu)
        elif from_window:
            (log_probs, _), actor_window_vjp = jax.vjp(actor_window, actor_pair)
        else:
            log_probs, _ = actor_window(actor_pair)
        z_actor = jax.vmap(coefficient, in_axes=(None, None, 0))(
            values[0, :w], values[0, w:], log_probs - tr.log_prob
        )  # [2]: at θ and at θ*, both with the current critic ν

        # g = ∇[−z ln π(aᵢ; sᵢ, ·) + l(sᵢ, ·)] at θ and θ* (z is a constant).
        ones = jnp.ones((num_points,), jnp.float32)
        if explicit:
            # ∂/∂μ at sᵢ of −z ln π(aᵢ; μ) + l(μ), then the perceptron's
            # backward from the window forward's hidden units at row 0.
            def loss_at_sample(mu_i, z):
                log_prob = policy.log_prob(mu_i, tr.action[0], pp)
                return -z * log_prob + policy.penalty(mu_i, pp)

            d_mu = jax.vmap(jax.grad(loss_at_sample))(mu[:, 0], z_actor)
            actor_grads = actor_net.backward(
                actor_pair, obs[0], actor_hidden[:, 0], d_mu
            )
        elif from_window:
            (actor_grads,) = actor_window_vjp((-z_actor[:, None] * first_row, ones))
        else:
            # Backward over the one state sᵢ only: a VJP of its own forward.
            def actor_at_sample(p):
                mu_i = nets.actor_apply(p, tr.obs[0])
                return policy.log_prob(mu_i, tr.action[0], pp), policy.penalty(mu_i, pp)

            _, actor_vjp = jax.vjp(jax.vmap(actor_at_sample), actor_pair)
            (actor_grads,) = actor_vjp((-z_actor, ones))
        g, g_anchor = split_points(actor_grads)
        actor_params, actor_opt = _apply_rule(
            rule,
            actor_tx,
            agent.actor_params,
            agent.actor_opt,
            g,
            g_anchor,
            hparams.actor_step_size,
            hparams.use_fixed_point,
        )

        # --- critic with the updated actor θ' (importance ratios under θ').
        if explicit:
            mu_new = actor_net.forward(actor_params[None], obs)[1][0]
        else:
            mu_new = nets.actor_apply(actor_params, tr.obs)
        log_ratios_new = policy.log_prob(mu_new, tr.action, pp) - tr.log_prob
        z_critic = jax.vmap(coefficient, in_axes=(0, 0, None))(
            values[:, :w], values[:, w:], log_ratios_new
        )  # [2]: at ν and at ν*
        # g = ∇[−z V̄(sᵢ; ·)] at ν and ν*.
        if explicit:
            critic_grads = critic_net.backward(
                critic_pair, states[0], critic_hidden[:, 0], -z_critic[:, None]
            )
        elif from_window:
            row0 = jnp.concatenate([first_row, jnp.zeros((w,), jnp.float32)])
            (critic_grads,) = critic_window_vjp(-z_critic[:, None] * row0)
        else:
            _, critic_vjp = jax.vjp(
                jax.vmap(lambda q: nets.critic_apply(q, tr.obs[0])), critic_pair
            )
            (critic_grads,) = critic_vjp(-z_critic)
        g, g_anchor = split_points(critic_grads)
        critic_params, critic_opt = _apply_rule(
            rule,
            critic_tx,
            agent.critic_params,
            agent.critic_opt,
            g,
            g_anchor,
            hparams.critic_step_size,
            hparams.use_fixed_point,
        )

        new_agent = AgentState(actor_params, critic_params, actor_opt, critic_opt)
        active = jnp.asarray(active, bool)
        info = ReplayInfo(
            offset=offset,
            truncation=truncation,
            actor_coefficient=z_actor[0],
            critic_coefficient=z_critic[0],
            active=active,
        )
        return tree_where(active, new_agent, agent), info

    return replay_step
