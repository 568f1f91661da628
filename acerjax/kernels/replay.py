"""Fused replay: the ν(t) replay steps of every learner in one kernel launch.

What it fuses: the learner's replay loop (``Learner.replay_loop``: a scan of
``acerjax.acer.replay_step.make_replay_step``, gradients at the sampled tuple)
for a batch of learners: per replay step the window's critic values at ν
and actor log-densities at θ and θ*, the randomised truncated coefficients
(eqs. 8, 9), the actor's gradients at (θ, θ*) for the sampled tuple, the
actor's step (Algorithm 3's fixed-point update, or θ − βg, by the learner's
``use_fixed_point``), the critic's coefficients with the updated actor θ′
and the critic's gradients and step at (ν, ν*). (i, K) of every replay step
are drawn outside, from the same bits as the reference (:mod:`.replay_layout`).

Grid: ``(L,)``, one program per learner; each program runs a
``fori_loop`` over its own ν replay steps (a per-learner bound: nothing
runs to the batch's maximum).

Resident: both perceptrons' θ, θ*, G, G* tiles and the two fixed-point
modules' scalars are the loop carry (registers, spilling to local memory
where a tile is large); they are read from HBM once per launch and written
once (the output buffers alias the inputs). The learner's database stays in
HBM: each replay step reads only the window rows up to min(K, first ended
row), in blocks of ``block_rows`` = R rows gathered at the ring's dynamic
offsets. Block 0 (the sampled tuple's) is read once and its forwards serve
the coefficients and the gradients; later blocks are read twice (under
θ/θ* and under θ′).

FLOP/byte budget per learner and replay step, with a = O H_A + H_A A and
c = O H_C + H_C the multiply-adds of one forward of one row (padded sizes)
and m the window rows evaluated (a multiple of R): window forwards
2 m (3a + 6c) − 4 R c FLOP (block 0 needs 3 actor and 4 critic forwards,
later blocks 3 and 6); backwards at the sampled row (as R-row contractions)
≈ 8 R (a + c); the two fixed-point updates ≈ 30 (P_A + P_C), P the padded
parameter counts. Octopus (O=16, H_A=64, A=8, H_C=128, R=8, m=8):
0.21 + 0.24 + 0.12 ≈ 0.57 MFLOP and ≈ 1 KB of database rows per replay
step; per launch and learner the state moves 2 × 16 (P_A + P_C) bytes
≈ 125 KB. Half-cheetah (O=32, H=256, A=8, R=8, m ≈ 16 for ρ = 0.9):
≈ 2.3 + 1.2 + 0.6 ≈ 4.1 MFLOP per replay step.

All dots are f32 at ``HIGHEST`` precision (Triton would use TF32); sizes are
padded to powers of two with exact zeros (Triton's rule); nothing loaded is
sliced. Off a GPU the kernel runs in Pallas interpret mode.

References:
  Wawrzyński & Tanwani (2013), Algorithm 2 lines 4–10, Algorithm 4 lines
  6–12, Algorithm 3, eqs. (8), (9).
"""

from __future__ import annotations

import dataclasses
import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax.experimental import pallas as pl

from acerjax.kernels import replay_math as rm

NUM_SCALAR_SLOTS = 16  # FixedPointScalars (12) padded to a power of two
HYPER_FIELDS = (
    "gamma",
    "alpha",
    "b",
    "use_fixed_point",
    "actor_step_size",
    "critic_step_size",
    "temperature",
    "sigma",
    "penalty_coef",
    "penalty_bound",
) + tuple(
    f"{net}_{f}" for net in ("actor", "critic") for f in rm.FixedPointLeaves._fields
)
NUM_HYPER_SLOTS = 64
META_FIELDS = ("oldest", "size", "num_replays", "unused")


def next_power_of_two(n: int) -> int:
    """The least power of two ≥ n (≥ 1)."""
    return 1 << max(0, (n - 1).bit_length())


@dataclasses.dataclass(frozen=True)
class FusedReplaySpec:
    """Static sizes and options of the fused replay kernel.

    Attributes:
      observation_size: O.
      action_size: actions of the softmax actor, or dimensions of the
        Gaussian one.
      discrete: softmax actor (True) or Gaussian (False).
      actor_hidden: N_A.
      critic_hidden: N_C.
      activation: ``"tanh"`` or ``"logistic"``.
      k_max: K is clipped here (the draws are already clipped).
      capacity: N, rows of each learner's database.
      num_steps: S, replay steps drawn per environment step (comp_steps).
      block_rows: R, window rows evaluated together (a power of two).
      num_warps: Triton warps per program.
    """

    observation_size: int
    action_size: int
    discrete: bool
    actor_hidden: int
    critic_hidden: int
    activation: str
    k_max: int
    capacity: int
    num_steps: int
    block_rows: int = 8
    num_warps: int = 4

    def __post_init__(self):
        for name in (
            "observation_size",
            "action_size",
            "actor_hidden",
            "critic_hidden",
            "capacity",
            "num_steps",
            "block_rows",
            "num_warps",
        ):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be an int >= 1, got {value!r}")
        if not isinstance(self.k_max, int) or self.k_max < 0:
            raise ValueError(f"k_max must be an int >= 0, got {self.k_max!r}")
        if next_power_of_two(self.block_rows) != self.block_rows:
            raise ValueError(
                f"block_rows must be a power of two, got {self.block_rows}"
            )
        if self.activation not in ("tanh", "logistic"):
            raise ValueError(
                f"activation must be tanh or logistic: {self.activation!r}"
            )

    # --- padded sizes ----------------------------------------------------
    @property
    def obs_pad(self) -> int:
        return next_power_of_two(self.observation_size)

    @property
    def actor_hidden_pad(self) -> int:
        return next_power_of_two(self.actor_hidden)

    @property
    def critic_hidden_pad(self) -> int:
        return next_power_of_two(self.critic_hidden)

    @property
    def action_pad(self) -> int:
        return next_power_of_two(self.action_size)

    # --- the database row (acerjax.acer.replay.TransitionLayout) ---------
    @property
    def action_columns(self) -> int:
        return 1 if self.discrete else self.action_size

    @property
    def row_size(self) -> int:
        """D = 2 O + action columns + 4."""
        return 2 * self.observation_size + self.action_columns + 4

    def columns(self) -> dict[str, int]:
        """First column of each field of a packed tuple row."""
        o, a = self.observation_size, self.action_columns
        return dict(
            obs=0,
            action=o,
            log_prob=o + a,
            reward=o + a + 1,
            next_obs=o + a + 2,
            terminated=2 * o + a + 2,
            truncated=2 * o + a + 3,
        )

    def tile_shapes(self) -> tuple[rm.Perceptron, rm.Perceptron]:
        """Padded (actor, critic) leaf shapes of one point."""
        o, ha, a, hc = (
            self.obs_pad,
            self.actor_hidden_pad,
            self.action_pad,
            self.critic_hidden_pad,
        )
        return (
            rm.Perceptron((o, ha), (1, ha), (ha, a), (1, a)),
            rm.Perceptron((o, hc), (1, hc), (1, hc), (1, 1)),
        )


class FusedState(NamedTuple):
    """The kernel's learner state, batched over L learners.

    Attributes:
      actor: leaves ``[L, 4, ...]``: θ, θ*, G, G* stacked on axis 1 (padded
        tiles, :meth:`FusedReplaySpec.tile_shapes`).
      critic: the same for ν.
      scalars: ``[L, 2, 16]`` float32: the actor's (row 0) and the critic's
        (row 1) :class:`~acerjax.kernels.replay_math.FixedPointScalars`.
    """

    actor: rm.Perceptron
    critic: rm.Perceptron
    scalars: jax.Array


class WindowBlock(NamedTuple):
    """Window rows ``offset + b R + [0, R)`` of one learner."""

    obs: jax.Array  # [R, O]
    next_obs: jax.Array  # [R, O]
    action: jax.Array  # [R] (softmax) or [R, A]
    log_prob: jax.Array  # [R]
    reward: jax.Array  # [R]
    terminated: jax.Array  # [R] bool
    ended: jax.Array  # [R] bool


def _kernel(spec: FusedReplaySpec, *refs):
    (data_ref, meta_ref, offset_ref, trunc_ref, hyper_ref) = refs[:5]
    actor_in, critic_in, scalars_in = refs[5:9], refs[9:13], refs[13]
    actor_out, critic_out, scalars_out, ok_out = (
        refs[14:18],
        refs[18:22],
        refs[22],
        refs[23],
    )
    R = spec.block_rows
    obs_size, out_size = spec.observation_size, spec.action_size
    cols = spec.columns()
    act = spec.activation

    def hyper(name):
        return hyper_ref[HYPER_FIELDS.index(name)]

    gamma, alpha = hyper("gamma"), hyper("alpha")
    log_b = jnp.log(hyper("b"))
    use_fp = hyper("use_fixed_point") > 0.5
    temperature, sigma = hyper("temperature"), hyper("sigma")
    pen_coef, pen_bound = hyper("penalty_coef"), hyper("penalty_bound")
    fp_hp = [
        rm.FixedPointLeaves(*(hyper(f"{net}_{f}") for f in rm.FixedPointLeaves._fields))
        for net in ("actor", "critic")
    ]
    oldest, size, num_replays = meta_ref[0], meta_ref[1], meta_ref[2]

    # Index vectors and masks (all power-of-two shapes).
    rows = jax.lax.iota(jnp.int32, R)
    lower = rows[:, None] >= rows[None, :]
    strict_lower = rows[:, None] > rows[None, :]
    row0 = jax.lax.broadcasted_iota(jnp.int32, (R, 1), 0) == 0
    obs_cols = jax.lax.broadcasted_iota(jnp.int32, (R, spec.obs_pad), 1)
    obs_mask = obs_cols < obs_size
    out_cols = jax.lax.broadcasted_iota(jnp.int32, (1, spec.action_pad), 1)
    out_mask = out_cols < out_size
    actor_hidden_mask = (
        jax.lax.broadcasted_iota(jnp.int32, (1, spec.actor_hidden_pad), 1)
        < spec.actor_hidden
    )
    critic_hidden_mask = (
        jax.lax.broadcasted_iota(jnp.int32, (1, spec.critic_hidden_pad), 1)
        < spec.critic_hidden
    )

    def load_columns(physical, first, count, cols2d, mask):
        # Clipped indices keep every access inside the row; masked to 0.
        index = first + jnp.minimum(cols2d, count - 1)
        return jnp.where(mask, data_ref[physical[:, None], index], 0.0)

    def load_block(offset, b) -> WindowBlock:
        logical = offset + b * R + rows
        physical = (oldest + logical) % spec.capacity
        if spec.discrete:
            action = data_ref[physical, cols["action"]]
        else:
            a_cols = jax.lax.broadcasted_iota(jnp.int32, (R, spec.action_pad), 1)
            action = load_columns(
                physical, cols["action"], out_size, a_cols, a_cols < out_size
            )
        terminated = data_ref[physical, cols["terminated"]] > 0.5
        truncated = data_ref[physical, cols["truncated"]] > 0.5
        newest = logical == size - 1
        return WindowBlock(
            obs=load_columns(physical, cols["obs"], obs_size, obs_cols, obs_mask),
            next_obs=load_columns(
                physical, cols["next_obs"], obs_size, obs_cols, obs_mask
            ),
            action=action,
            log_prob=data_ref[physical, cols["log_prob"]],
            reward=data_ref[physical, cols["reward"]],
            terminated=terminated,
            ended=terminated | truncated | newest | (logical >= size),
        )

    def actor_outputs(p, blk):
        """``(hidden [R, H], μ [R, A], ln π(a) [R], π [R, A] or None)`` at p."""
        h, mu = rm.actor_forward(p, blk.obs, act, actor_hidden_mask)
        if spec.discrete:
            log_prob, probs = rm.softmax_log_prob(mu, blk.action, out_mask, temperature)
            return h, mu, log_prob, probs
        return h, mu, rm.gaussian_log_prob(mu, blk.action, sigma, out_size), None

    def critic_outputs(q, blk):
        """``(hidden at s [R, H], d [R])``, d_k = r_k + γ V̄(s′_k) − V̄(s_k) at q.

        V̄(s′_k) counts as 0 where s′_k is terminal.
        """
        h, v = rm.critic_forward(q, blk.obs, act, critic_hidden_mask)
        _, v_next = rm.critic_forward(q, blk.next_obs, act, critic_hidden_mask)
        return h, blk.reward + gamma * jnp.where(blk.terminated, 0.0, v_next) - v

    def window_coefficients(offset, truncation, first, critic_points, actor_points):
        """z for every (critic point, actor point) pair, over the window.

        ``first = (include, seen, ds, log_ratios)`` is block 0 (rows 0..R−1),
        which the caller evaluates itself and keeps for the gradients; the
        loop evaluates further blocks while one of their rows can be included
        (row ≤ K, no earlier row ended): only the rows the sampled K needs.
        """
        pairs = [
            (c, a) for c in range(len(critic_points)) for a in range(len(actor_points))
        ]
        zero = jnp.float32(0.0)

        def add(accs, include, ds, ratios, k):
            return tuple(
                rm.coefficient_block(
                    acc,
                    ds[c],
                    ratios[a],
                    include,
                    k.astype(jnp.float32),
                    alpha=alpha,
                    log_b=log_b,
                    lower=lower,
                )
                for acc, (c, a) in zip(accs, pairs, strict=True)
            )

        def cond(carry):
            b, seen = carry[0], carry[1]
            return (b * R <= truncation) & (seen == 0.0)

        def body(carry):
            b, seen, accs = carry
            blk = load_block(offset, b)
            k = b * R + rows
            include, seen = rm.window_mask(blk.ended, k, truncation, seen, strict_lower)
            ds = [critic_outputs(q, blk)[1] for q in critic_points]
            ratios = [actor_outputs(p, blk)[2] - blk.log_prob for p in actor_points]
            return b + 1, seen, add(accs, include, ds, ratios, k)

        include, seen, ds, ratios = first
        accs = add(tuple((zero, zero) for _ in pairs), include, ds, ratios, rows)
        _, _, accs = jax.lax.while_loop(cond, body, (jnp.int32(1), seen, accs))
        return [z for z, _ in accs]

    def actor_gradient(p, blk, outputs, z):
        """∇[−z ln π(aᵢ; sᵢ, p) + l(sᵢ, p)] from block 0's forward at p."""
        h, mu, _, probs = outputs
        if spec.discrete:
            chosen = out_cols.astype(jnp.float32) == blk.action[:, None]
            d_log = (rm.indicator(chosen) - probs) / temperature
        else:
            d_log = (blk.action - mu) / sigma / sigma
        d_mu = -z * d_log + rm.penalty_slope(mu, pen_coef, pen_bound)
        d_mu = jnp.where(row0 & out_mask, d_mu, 0.0)
        return rm.actor_backward(p, blk.obs, h, d_mu, act)

    def critic_gradient(q, blk, hidden, z):
        """∇[−z V̄(sᵢ; q)] from block 0's hidden units at q."""
        d_v = jnp.where(row0, -z, 0.0)
        return rm.critic_backward(q, blk.obs, hidden, d_v, act)

    def replay_step(j, carry):
        actor, critic = carry
        offset, truncation = offset_ref[j], trunc_ref[j]
        # Block 0 holds the sampled tuple: its forwards serve the
        # coefficients and the gradients.
        sample = load_block(offset, 0)
        include, seen = rm.window_mask(
            sample.ended, rows, truncation, jnp.float32(0.0), strict_lower
        )
        # --- actor: z at θ and θ* with the current critic ν.
        hidden_nu, d_nu = critic_outputs(critic.params, sample)
        at_theta = actor_outputs(actor.params, sample)
        at_anchor = actor_outputs(actor.anchor, sample)
        first = (
            include,
            seen,
            [d_nu],
            [at_theta[2] - sample.log_prob, at_anchor[2] - sample.log_prob],
        )
        z_theta, z_anchor = window_coefficients(
            offset, truncation, first, [critic.params], [actor.params, actor.anchor]
        )
        actor = rm.step_rule(
            actor,
            actor_gradient(actor.params, sample, at_theta, z_theta),
            actor_gradient(actor.anchor, sample, at_anchor, z_anchor),
            fp_hp[0],
            hyper("actor_step_size"),
            use_fp,
        )
        # --- critic: z at ν and ν* with the updated actor θ′.
        hidden_anchor, d_anchor = critic_outputs(critic.anchor, sample)
        log_prob_new = actor_outputs(actor.params, sample)[2]
        first = (include, seen, [d_nu, d_anchor], [log_prob_new - sample.log_prob])
        z_nu, z_nu_anchor = window_coefficients(
            offset, truncation, first, [critic.params, critic.anchor], [actor.params]
        )
        critic = rm.step_rule(
            critic,
            critic_gradient(critic.params, sample, hidden_nu, z_nu),
            critic_gradient(critic.anchor, sample, hidden_anchor, z_nu_anchor),
            fp_hp[1],
            hyper("critic_step_size"),
            use_fp,
        )
        return actor, critic

    def read_net(tile_refs, n) -> rm.NetState:
        points = [rm.Perceptron(*(r[i] for r in tile_refs)) for i in range(4)]
        scalars = rm.FixedPointScalars(
            *(scalars_in[n, f] for f in range(len(rm.FixedPointScalars._fields)))
        )
        return rm.NetState(*points, scalars)

    actor, critic = jax.lax.fori_loop(
        0, num_replays, replay_step, (read_net(actor_in, 0), read_net(critic_in, 1))
    )

    for n, (tile_refs, net) in enumerate(((actor_out, actor), (critic_out, critic))):
        points = (net.params, net.anchor, net.grad_sum, net.anchor_grad_sum)
        for i, point in enumerate(points):
            for ref, leaf in zip(tile_refs, point, strict=True):
                ref[i] = leaf
        for f in range(NUM_SCALAR_SLOTS):
            value = net.scalars[f] if f < len(net.scalars) else scalars_in[n, f]
            scalars_out[n, f] = value
    ok_out[0] = rm.indicator(rm.net_ok(actor) & rm.net_ok(critic))


def _learner_spec(shape) -> pl.BlockSpec:
    """One learner's block of an ``[L, ...]`` array (the learner axis squeezed)."""
    rest = tuple(shape[1:])

    def index_map(learner):
        return (learner,) + (0,) * len(rest)

    return pl.BlockSpec((None, *rest), index_map)


@functools.partial(jax.jit, static_argnames=("spec", "interpret"))
def fused_replay(
    spec: FusedReplaySpec,
    state: FusedState,
    data: jax.Array,
    meta: jax.Array,
    offsets: jax.Array,
    truncations: jax.Array,
    hyper: jax.Array,
    *,
    interpret: bool = False,
) -> tuple[FusedState, jax.Array]:
    """Run ``meta[:, 2]`` replay steps of every learner in one kernel launch.

    Args:
      spec: static sizes and options.
      state: the learners' :class:`FusedState` (donate it: outputs alias it).
      data: ``[L, N, D]`` float32, each learner's packed database
        (``acerjax.acer.replay.ReplayBuffer.data``).
      meta: ``[L, 4]`` int32: oldest row, size, ν (replay steps to run), 0.
      offsets: ``[L, S]`` int32, the logical index i of each replay step.
      truncations: ``[L, S]`` int32, its K (clipped at k_max).
      hyper: ``[L, 64]`` float32, the numeric leaves named by
        :data:`HYPER_FIELDS` (rest zero).
      interpret: run in Pallas interpret mode (any backend).

    Returns:
      ``(state, ok)``: the state after the ν replay steps and ``ok [L]`` bool,
      False for a learner whose θ, ν, θ*, ν* or step-sizes are non-finite or
      whose fixed-point states hold a NaN (the learner's fault rule freezes
      it and flags it).
    """
    num_learners = data.shape[0]
    inputs = (data, meta, offsets, truncations, hyper, *state.actor, *state.critic)
    inputs = inputs + (state.scalars,)
    out_shape = [jax.ShapeDtypeStruct(x.shape, x.dtype) for x in inputs[5:]]
    out_shape.append(jax.ShapeDtypeStruct((num_learners, 1), jnp.float32))
    compiler_params = None
    if not interpret:
        from jax.experimental.pallas import triton as plgpu

        compiler_params = plgpu.CompilerParams(num_warps=spec.num_warps, num_stages=1)
    outputs = pl.pallas_call(
        functools.partial(_kernel, spec),
        grid=(num_learners,),
        in_specs=[_learner_spec(x.shape) for x in inputs],
        out_specs=[_learner_spec(s.shape) for s in out_shape],
        out_shape=out_shape,
        input_output_aliases={5 + i: i for i in range(9)},
        interpret=interpret,
        compiler_params=compiler_params,
        name="fused_replay",
    )(*inputs)
    new_state = FusedState(
        actor=rm.Perceptron(*outputs[0:4]),
        critic=rm.Perceptron(*outputs[4:8]),
        scalars=outputs[8],
    )
    return new_state, outputs[9][:, 0] > 0.5
