"""One ACER replay step: actor then critic, constant (Alg. 2) or fixed point (Alg. 4).

A replay step draws one database index i and one K ~ Geom(ρ) and, with that
same (i, K), forms

    actor:  g  = −φ̂ᵢ(θ, ν)  + ∇l(sᵢ, θ),     g* = −φ̂ᵢ(θ*, ν) + ∇l(sᵢ, θ*)
    critic: g  = −ψ̂ᵢ(θ', ν),                 g* = −ψ̂ᵢ(θ', ν*)

where θ' is the actor after its update (actor first, Algorithm 4 lines 8–11),
θ* and ν* the anchors of the two fixed-point modules, φ̂ = ∇ ln π(aᵢ; sᵢ, ·) z
and ψ̂ = ∇V̄(sᵢ; ·) z (eqs. 8, 9). The step rule
(:mod:`acerjax.acer.step_rules`) moves θ and ν: by default the fixed-point
module with (g, g*) or θ − β g, per learner; an optax rule needs no anchor,
so each network is evaluated at θ alone.

**The window, as far as it counts.** z sums over the tuples i, i+1, … up to
K (and the first episode end), at most K_max + 1 of them; K has mean
ρ/(1 − ρ) (4 for ρ = 0.8) against K_max = 41. The networks are therefore
evaluated on blocks of ``window_block`` consecutive tuples in a
``lax.while_loop`` that stops after the block holding row K or an episode
end (:func:`acerjax.acer.estimators.accumulate_coefficient` carries the
partial sum). Under ``vmap`` the loop runs until every learner of the batch
is done; a learner that is done keeps its sum. The actor's pass evaluates
the critic at ν and ν* and keeps the values, so the critic's pass (after
the actor's update) evaluates only the actor at θ'. The gradients need only
the sampled tuple (z is a constant): a VJP of a one-state forward at the
points.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct
from optax.tree_utils import tree_where

from acerjax.acer.config import AcerHParams, check_int
from acerjax.acer.estimators import (
    CoefficientSum,
    accumulate_coefficient,
    truncation_from_bits,
)
from acerjax.acer.networks import AcerNetworks
from acerjax.acer.policies import Policy
from acerjax.acer.replay import ReplayBuffer, Window, offset_from_bits, read_window
from acerjax.acer.step_rules import DEFAULT_STEP_RULE, StepRule

WINDOW_BLOCK = 8
"""Window rows per block on a CPU (``docs/bench_replay.md`` compares block sizes)."""


def default_window_block(k_max: int, backend: str | None = None) -> int:
    """Window rows per block for ``backend`` (default: JAX's default backend).

    On a CPU the window is evaluated in blocks of :data:`WINDOW_BLOCK` rows
    while rows count (K has mean ρ/(1 − ρ) against K_max + 1 rows). On a
    GPU each trip of that loop costs launches and a host round trip, so
    the whole window (K_max + 1 rows) is one block, with no loop: at 50
    learners on an H200, 3.4× (octopus) and 4.2× (half-cheetah) faster per
    environment step than blocks of 8 (``docs/kernels.md``).
    """
    backend = backend or jax.default_backend()
    return k_max + 1 if backend == "gpu" else WINDOW_BLOCK


@struct.dataclass
class AgentState:
    """Parameters and step-rule states of one learner.

    Attributes:
      actor_params: θ ``[P_A]``, the current actor (the one that acts, unless
        the step rule says otherwise: ``StepRule.acting_params``).
      critic_params: ν ``[P_C]``, the current critic.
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


def agent_init(
    networks: AcerNetworks,
    key: jax.Array,
    hparams: AcerHParams,
    rule: StepRule = DEFAULT_STEP_RULE,
) -> AgentState:
    """Random θ₀, ν₀ and the step rule's states at them.

    By default FP_INITIALIZE(θ₀), FP_INITIALIZE(ν₀); constant learners carry
    the fixed-point states too (so all learners share one state structure)
    but never change them. An ``OptaxRule`` gives ``tx.init(θ₀)``,
    ``tx.init(ν₀)``.
    """
    actor_params, critic_params = networks.init(key)
    actor_tx, critic_tx = rule.transforms(hparams)
    return AgentState(
        actor_params=actor_params,
        critic_params=critic_params,
        actor_opt=actor_tx.init(actor_params),
        critic_opt=critic_tx.init(critic_params),
    )


def replay_bits(key: jax.Array, num_steps: int | None = None) -> jax.Array:
    """The random bits of one replay step, ``uint32[2]`` (or ``[num_steps, 2]``).

    Row ``[index bits, K bits]`` (:func:`acerjax.acer.replay.offset_from_bits`,
    :func:`acerjax.acer.estimators.truncation_from_bits`). The learner draws
    the bits of all ``comp_steps`` replay steps of an environment step with
    one call.
    """
    shape = (2,) if num_steps is None else (num_steps, 2)
    return jax.random.bits(key, shape, jnp.uint32)


@dataclasses.dataclass(frozen=True)
class ReplayStepSpec:
    """Static ingredients of a replay step.

    Attributes:
      networks: actor and critic.
      policy: the actor's distribution.
      k_max: K is clipped here; the window holds at most ``k_max + 1`` tuples.
      step_rule: how θ and ν move given g (and g* if the rule has an
        anchor); :mod:`acerjax.acer.step_rules`.
      window_block: window rows the networks are evaluated on per loop
        iteration (same z for every value up to rounding); ``None``:
        :func:`default_window_block` for the default backend, fixed when the
        spec is made.
    """

    networks: AcerNetworks
    policy: Policy
    k_max: int
    step_rule: StepRule = DEFAULT_STEP_RULE
    window_block: int | None = None

    def __post_init__(self):
        if not isinstance(self.step_rule, StepRule):
            raise ValueError(f"step_rule must be a StepRule, got {self.step_rule!r}")
        if self.window_block is None:
            block = default_window_block(self.k_max)
            object.__setattr__(self, "window_block", block)
        check_int("window_block", self.window_block)


def window_rows(
    spec: ReplayStepSpec, buffer: ReplayBuffer, offset: jax.Array
) -> Window:
    """The window: tuples i, i+1, … as one gather, ``[R]`` rows.

    R = K_max + 1 rounded up to whole blocks; rows past K_max never count
    (K ≤ K_max). The loops below slice blocks of this small array: the
    database itself stays out of them (XLA would copy it into every loop).
    """
    block = spec.window_block
    return read_window(buffer, offset, -(-(spec.k_max + 1) // block) * block)


def _sum_over_window(spec, window, truncation, hparams, terms, shape, extra):
    """z of eqs. (8)–(9), ``shape`` of them, summed block by block while rows count.

    ``terms(start, rows, extra) -> (log_ratios, values, next_values, extra)``
    evaluates the networks on the block of rows ``start … start + B − 1``.
    Blocks at start = 0, B, 2B, … run in a ``lax.while_loop`` that stops
    after the block holding row K or an episode end (``acc.alive`` false).
    Under ``vmap`` the loop runs until every learner is done; a learner that
    is done keeps its carry. A window of one block is evaluated once, with
    no loop.
    """
    block = spec.window_block

    def more_rows(carry):
        start, acc, _ = carry
        return (start <= truncation) & acc.alive

    def next_block(carry):
        start, acc, extra = carry
        rows = jax.tree.map(
            lambda x: jax.lax.dynamic_slice_in_dim(x, start, block), window
        )
        log_ratios, values, next_values, extra = terms(start, rows, extra)
        tr = rows.transition
        acc = accumulate_coefficient(
            acc,
            start,
            tr.reward,
            values,
            next_values,
            log_ratios,
            tr.terminated,
            rows.ended,
            truncation,
            gamma=hparams.gamma,
            alpha=hparams.alpha,
            b=hparams.b,
        )
        return start + block, acc, extra

    carry = (jnp.int32(0), CoefficientSum.empty(shape), extra)
    if window.ended.shape[0] == block:
        _, acc, extra = next_block(carry)
    else:
        _, acc, extra = jax.lax.while_loop(more_rows, next_block, carry)
    return acc.z, extra


def actor_coefficient(
    spec: ReplayStepSpec,
    window: Window,
    truncation: jax.Array,
    thetas: jax.Array,
    nus: jax.Array,
    hparams: AcerHParams,
) -> tuple[jax.Array, jax.Array]:
    """z of eq. (8) at each actor point, with the current critic ``nus[0]``.

    Math:
      z(θ, ν) = Σ_{k=0}^{K'} α^k d_{i+k}(ν) min{Π_{j≤k} ρ_{i+j}(θ), b},
      ρ_j(θ) = π(a_j; s_j, θ)/π_j, K' = min(K, first episode end).

    The rows are evaluated in blocks of ``spec.window_block`` until
    the block that holds row K'. The critic is evaluated at every point of
    ``nus`` on the s and s′ of those rows: the critic's coefficient
    (:func:`critic_coefficient`) reuses the values.

    Args:
      spec: networks, policy, K_max, block size.
      window: :func:`window_rows`.
      truncation: K.
      thetas: ``[p_a, P_A]`` actor points (θ, θ*).
      nus: ``[p_c, P_C]`` critic points, the current ν first.
      hparams: γ, α, b and the policy's leaves.

    Returns:
      ``(z [p_a], values [p_c, 2, R])``: V̄(s_{i+k}) and V̄(s′_{i+k}) at each
      critic point for the rows read (R = K_max + 1 rounded up to blocks;
      rows not read are 0). z is a constant for the gradients.
    """
    nets, policy = spec.networks, spec.policy

    def terms(start, rows, values):
        tr = rows.transition
        mu = jax.vmap(nets.actor_apply, in_axes=(0, None))(thetas, tr.obs)
        log_ratios = policy.log_prob(mu, tr.action, hparams) - tr.log_prob  # [p_a, B]
        states = jnp.concatenate([tr.obs, tr.next_obs], axis=0)  # [2B, O]
        v = jax.vmap(nets.critic_apply, in_axes=(0, None))(nus, states)
        v = v.reshape(nus.shape[0], 2, spec.window_block)  # [p_c, s | s′, B]
        zero = jnp.int32(0)  # int32 like start, also under jax_enable_x64
        values = jax.lax.dynamic_update_slice(values, v, (zero, zero, start))
        return log_ratios, v[0, 0], v[0, 1], values

    values = jnp.zeros((nus.shape[0], 2, window.ended.shape[0]), jnp.float32)
    shape = (thetas.shape[0],)
    return _sum_over_window(spec, window, truncation, hparams, terms, shape, values)


def critic_coefficient(
    spec: ReplayStepSpec,
    window: Window,
    truncation: jax.Array,
    theta: jax.Array,
    values: jax.Array,
    hparams: AcerHParams,
) -> jax.Array:
    """z of eq. (9) at each critic point, with the actor ``theta`` (θ').

    The same sum as :func:`actor_coefficient` over the same rows (the rows
    that count depend on K and the episode ends only), with the importance
    ratios of ``theta`` and the critic's values that
    :func:`actor_coefficient` computed.

    ``theta`` ``[P_A]`` is the updated actor θ', ``values`` ``[p_c, 2, R]``
    come from :func:`actor_coefficient`; the other arguments are as there.
    Returns ``[p_c]`` coefficients (constants for the gradients).
    """
    nets, policy = spec.networks, spec.policy

    def terms(start, rows, _):
        tr = rows.transition
        mu = nets.actor_apply(theta, tr.obs)
        log_ratios = policy.log_prob(mu, tr.action, hparams) - tr.log_prob  # [B]
        v = jax.lax.dynamic_slice_in_dim(values, start, spec.window_block, axis=2)
        return log_ratios, v[:, 0], v[:, 1], None

    shape = (values.shape[0],)
    z, _ = _sum_over_window(spec, window, truncation, hparams, terms, shape, None)
    return z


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

    Returns:
      ``replay_step``; for one learner (unbatched): ``agent`` an
      :class:`AgentState`, ``buffer`` its database, ``bits`` its random
      bits ``uint32[2]`` (:func:`replay_bits`: index i, then K),
      ``active`` a bool scalar (False ⇒ the agent is returned bit-identical),
      ``hparams`` scalar leaves. ``vmap`` it for a batch of learners.

    References:
      Wawrzyński & Tanwani (2013), Algorithm 2 lines 4–10, Algorithm 4 lines
      6–12, eqs. (8), (9); ``docs/algorithm.md``.
    """
    nets, policy, rule = spec.networks, spec.policy, spec.step_rule

    def points(params, opt_state):
        """``[p, P]``: the current point, then the anchor if the rule has one."""
        anchor = rule.anchor(opt_state)
        return params[None] if anchor is None else jnp.stack([params, anchor])

    def split_points(grads):
        """``(g, g*)`` from ``[p, P]`` gradients (g* None without an anchor)."""
        return grads[0], (grads[1] if len(grads) > 1 else None)

    def replay_step(agent, buffer, bits, active, hparams):
        actor_tx, critic_tx = rule.transforms(hparams)

        # --- Line 7: draw i, and K ~ Geom(ρ) for all four estimates (eq. 8).
        offset = offset_from_bits(buffer, bits[0])
        truncation = truncation_from_bits(bits[1], hparams.rho, spec.k_max)
        window = window_rows(spec, buffer, offset)  # [R] rows from i on
        s_i, a_i = window.transition.obs[0], window.transition.action[0]

        # --- Lines 8–9: the actor. z at θ and θ*, both with the critic ν
        # (and the critic's values at ν and ν* for lines 10–11).
        thetas = points(agent.actor_params, agent.actor_opt)
        nus = points(agent.critic_params, agent.critic_opt)
        z_actor, values = actor_coefficient(
            spec, window, truncation, thetas, nus, hparams
        )  # [p], [p, 2, R]

        # g = ∇[−z ln π(aᵢ; sᵢ, ·) + l(sᵢ, ·)] at θ and θ*: a VJP of the
        # one-state forward (z is a constant).
        def actor_at_sample(theta):
            mu = nets.actor_apply(theta, s_i)
            return policy.log_prob(mu, a_i, hparams), policy.penalty(mu, hparams)

        _, actor_vjp = jax.vjp(jax.vmap(actor_at_sample), thetas)
        (actor_grads,) = actor_vjp((-z_actor, jnp.ones_like(z_actor)))
        g, g_anchor = split_points(actor_grads)
        actor_params, actor_opt = rule.update(
            actor_tx,
            agent.actor_params,
            agent.actor_opt,
            g,
            g_anchor,
            hparams.actor_step_size,
            hparams.use_fixed_point,
        )

        # --- Lines 10–11: the critic. z at ν and ν*, with the updated actor θ'.
        z_critic = critic_coefficient(
            spec, window, truncation, actor_params, values, hparams
        )  # [p]

        # g = ∇[−z V̄(sᵢ; ·)] at ν and ν*.
        _, critic_vjp = jax.vjp(jax.vmap(lambda nu: nets.critic_apply(nu, s_i)), nus)
        (critic_grads,) = critic_vjp(-z_critic)
        g, g_anchor = split_points(critic_grads)
        critic_params, critic_opt = rule.update(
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
