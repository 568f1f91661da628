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

Where the state lives: both perceptrons' θ, θ*, G, G* stay in the output
buffers (which alias the inputs: the state is updated in place, in L1/L2,
never copied); the loop carries only the two fixed-point modules' scalars.
Each use reads what it needs where it is used — a layer's weights row by row,
the fixed-point passes piece by piece (w1 in blocks of 8 rows) — so register
use does not grow with the networks: the half-cheetah's 160-unit
perceptrons compile without spills, as the octopus's do
(``tests/kernels/test_fused_replay_gpu_compile.py``). A block barrier orders
each pass's stores before the next pass's loads. Layers are sums of outer
products (x Wᵀ as Σ_k x_k ⊗ W_k, outputs as row reductions), not ``dot``s:
Triton's float32 FMA dot holds every product term of a thread's outputs in
registers. The database stays in HBM: each replay step reads only the window
rows up to min(K, first ended row), in blocks of ``block_rows`` = R rows
gathered at the ring's dynamic offsets, and the observations column by
column where a layer needs them.

FLOP/byte budget per learner and replay step, with a = O H_A + H_A A and
c = O H_C + H_C the multiply-adds of one forward of one row (padded sizes)
and m the window rows evaluated (a multiple of R): window forwards
2 m (3a + 6c) plus the sampled row's forwards again for the gradients;
the two fixed-point passes ≈ 30 (P_A + P_C), P the padded parameter
counts, and they read and write θ, θ*, G, G* once each (≈ 2 × 16 P bytes,
from L1/L2). Octopus (O=16, H_A=64, A=8, H_C=128, R=8, m=8): ≈ 0.6 MFLOP
and ≈ 1 KB of database rows per replay step. Half-cheetah (O=32, H=256,
A=8, R=8, m ≈ 16 for ρ = 0.9): ≈ 4 MFLOP per replay step.

Every product is a float32 multiply-add (no TF32); sizes are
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
from jax.experimental.pallas import triton as plgpu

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
NUM_HYPER_SLOTS = 32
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
      scaling, hbar_floor, increment: the fixed-point module's static options
        (``acerjax.optim.fixed_point``).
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
    scaling: str = "max"
    hbar_floor: str = "sq_norm"
    increment: str = "rel"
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
        for name, allowed in (
            ("scaling", ("max", "decay", "current")),
            ("hbar_floor", ("sq_norm", "scaled")),
            ("increment", ("rel", "exp")),
        ):
            if getattr(self, name) not in allowed:
                raise ValueError(
                    f"{name} must be one of {allowed}: {getattr(self, name)!r}"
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


class _Block(NamedTuple):
    """Window rows ``offset + b R + [0, R)`` of one learner.

    The observations stay in the database: a layer reads them column by
    column (``physical`` rows) where it needs them.
    """

    physical: jax.Array  # [R] int32, the rows' places in the ring
    action: jax.Array  # [R] (softmax) or [R, A]
    log_prob: jax.Array  # [R]
    reward: jax.Array  # [R]
    terminated: jax.Array  # [R] bool
    ended: jax.Array  # [R] bool


# Rows of the point axis of every tile ref ``[4, ...]``.
PARAMS, ANCHOR, GRAD_SUM, ANCHOR_GRAD_SUM = range(4)
# Rows of w1 handled together by the fixed-point passes: the widest tile is
# streamed through registers in pieces of this many rows.
W1_PIECE_ROWS = 8


class _Piece(NamedTuple):
    """A part of one leaf of a network's tiles: leaf index, first row, rows.

    ``rows`` None: the whole leaf. The pieces of a network partition its
    parameters: w1 in row slices of :data:`W1_PIECE_ROWS`, b1, w2, b2 whole.
    """

    leaf: int
    start: jax.Array | int
    rows: int | None


class _Grads(NamedTuple):
    """A gradient at the sampled tuple, as the outer products it is made of.

    ∂w1 = x ⊗ ∂b1 with x the sampled observation (read piece by piece from
    the database); ``w2`` and ``b2`` are those leaves' gradients, whole.
    """

    b1: jax.Array  # [1, H]
    w2: jax.Array  # [H, A] (actor) or [1, H] (critic)
    b2: jax.Array  # [1, A] (actor) or [1, 1] (critic)


def _for_each_piece(tile: rm.Perceptron, fn, carry):
    """``carry = fn(piece, carry)`` over the pieces of one network's tiles.

    w1's row blocks go through a ``fori_loop`` (one block in registers at a
    time: unrolled, the compiler interleaves them and spills); b1, w2, b2
    follow whole. ``tile`` holds the padded shapes.
    """
    rows = min(W1_PIECE_ROWS, tile.w1[0])

    def w1_block(c, carry):
        return fn(_Piece(0, c * rows, rows), carry)

    carry = jax.lax.fori_loop(0, tile.w1[0] // rows, w1_block, carry)
    for leaf in (1, 2, 3):
        carry = fn(_Piece(leaf, 0, None), carry)
    return carry


def _kernel(spec: FusedReplaySpec, interpret: bool, *refs):
    (data_ref, meta_ref, offset_ref, trunc_ref, hyper_ref) = refs[:5]
    scalars_in = refs[13]
    # The state is read from the outputs, which alias the inputs (refs 5–12)
    # and so start as their copy; every replay step updates it in place.
    actor_ref = rm.Perceptron(*refs[14:18])  # each [4, ...]: θ, θ*, G, G*
    critic_ref = rm.Perceptron(*refs[18:22])
    scalars_out, ok_out = refs[22], refs[23]
    R = spec.block_rows
    obs_size, out_size = spec.observation_size, spec.action_size
    cols = spec.columns()
    act = spec.activation
    options = dict(
        scaling=spec.scaling, hbar_floor=spec.hbar_floor, increment=spec.increment
    )
    actor_tiles, critic_tiles = spec.tile_shapes()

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
    out_cols = jax.lax.broadcasted_iota(jnp.int32, (1, spec.action_pad), 1)
    out_mask = out_cols < out_size
    out_index = jax.lax.iota(jnp.int32, spec.action_pad)
    actor_hidden_mask = (
        jax.lax.broadcasted_iota(jnp.int32, (1, spec.actor_hidden_pad), 1)
        < spec.actor_hidden
    )
    critic_hidden_mask = (
        jax.lax.broadcasted_iota(jnp.int32, (1, spec.critic_hidden_pad), 1)
        < spec.critic_hidden
    )

    def sync():
        # Orders one pass's stores to the state before the next pass's loads
        # by other threads of the program (interpret mode runs sequentially).
        if not interpret:
            plgpu.debug_barrier()

    def load_block(offset, b) -> _Block:
        logical = offset + b * R + rows
        physical = (oldest + logical) % spec.capacity
        if spec.discrete:
            action = data_ref[physical, cols["action"]]
        else:
            a_cols = jax.lax.broadcasted_iota(jnp.int32, (R, spec.action_pad), 1)
            # Clipped indices keep every access inside the row; masked to 0.
            index = cols["action"] + jnp.minimum(a_cols, out_size - 1)
            action = jnp.where(
                a_cols < out_size, data_ref[physical[:, None], index], 0.0
            )
        terminated = data_ref[physical, cols["terminated"]] > 0.5
        truncated = data_ref[physical, cols["truncated"]] > 0.5
        newest = logical == size - 1
        return _Block(
            physical=physical,
            action=action,
            log_prob=data_ref[physical, cols["log_prob"]],
            reward=data_ref[physical, cols["reward"]],
            terminated=terminated,
            ended=terminated | truncated | newest | (logical >= size),
        )

    # --- the networks, read from the state in memory where they are used.
    # No tile-sized dot: Triton's float32 FMA dot would hold every product
    # term of a thread's outputs in registers (255 and spills for 160-unit
    # layers); sums of outer products and row reductions stream instead.
    def hidden_layer(net_ref, i, physical, first, mask):
        """σ(x W1 + b1) ``[R, H]`` for the observations at column ``first``."""

        def add_column(k, acc):
            x_k = data_ref[physical, first + k]  # [R]
            return acc + x_k[:, None] * net_ref.w1[i, pl.ds(k, 1), :]

        zero = jnp.zeros((R, mask.shape[1]), jnp.float32)
        pre = jax.lax.fori_loop(0, obs_size, add_column, zero)
        return rm.activate(pre + net_ref.b1[i], act, mask)

    def actor_outputs(i, blk):
        """``(hidden [R, H], μ [R, A], ln π(a) [R], π [R, A] or None)`` at θ_i."""
        h = hidden_layer(actor_ref, i, blk.physical, cols["obs"], actor_hidden_mask)
        mu = jnp.zeros((R, spec.action_pad), jnp.float32)
        for a in range(out_size):
            column = actor_ref.w2[i, :, a]  # [H]
            mu_a = jnp.sum(h * column[None, :], axis=1)
            mu = mu + jnp.where(out_cols == a, mu_a[:, None], 0.0)
        mu = mu + actor_ref.b2[i]
        if spec.discrete:
            log_prob, probs = rm.softmax_log_prob(mu, blk.action, out_mask, temperature)
            return h, mu, log_prob, probs
        return h, mu, rm.gaussian_log_prob(mu, blk.action, sigma, out_size), None

    def critic_value(i, physical, first):
        """``(hidden [R, H], V̄ [R])`` at ν_i."""
        h = hidden_layer(critic_ref, i, physical, first, critic_hidden_mask)
        w2, b2 = critic_ref.w2[i], critic_ref.b2[i]
        return h, jnp.sum(h * w2, axis=1) + jnp.sum(b2)

    def critic_outputs(i, blk):
        """d_k = r_k + γ V̄(s′_k) − V̄(s_k) ``[R]`` at ν_i (V̄(s′_k) = 0 if terminal)."""
        _, v = critic_value(i, blk.physical, cols["obs"])
        _, v_next = critic_value(i, blk.physical, cols["next_obs"])
        return blk.reward + gamma * jnp.where(blk.terminated, 0.0, v_next) - v

    # --- the state in memory, piece by piece for the updates.
    def piece_index(piece: _Piece, i):
        if piece.rows is None:
            return (i,)
        return (i, pl.ds(piece.start, piece.rows), slice(None))

    def load(net_ref, piece, i):
        return net_ref[piece.leaf][piece_index(piece, i)]

    def store(net_ref, piece, i, value):
        net_ref[piece.leaf][piece_index(piece, i)] = value

    def piece_grad(grads: _Grads, piece: _Piece, sample_row):
        if piece.leaf > 0:
            return grads[piece.leaf - 1]
        # ∂w1 rows start … start + rows − 1: x ⊗ ∂b1 (padding rows: x = 0).
        k = piece.start + jax.lax.iota(jnp.int32, piece.rows)
        index = cols["obs"] + jnp.minimum(k, obs_size - 1)
        x = jnp.where(k < obs_size, data_ref[sample_row, index], 0.0)
        return x[:, None] * grads.b1

    def window_coefficients(offset, truncation, first, critic_points, actor_points):
        """z for every (critic point, actor point) pair, over the window.

        ``first = (include, seen, ds, log_ratios)`` is block 0 (rows 0..R−1),
        which the caller evaluates itself; the loop evaluates further blocks
        while one of their rows can be included (row ≤ K, no earlier row
        ended): only the rows the sampled K needs. Points are point rows of
        the critic's and the actor's tiles.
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
            ds = [critic_outputs(q, blk) for q in critic_points]
            ratios = [actor_outputs(p, blk)[2] - blk.log_prob for p in actor_points]
            return b + 1, seen, add(accs, include, ds, ratios, k)

        include, seen, ds, ratios = first
        accs = add(tuple((zero, zero) for _ in pairs), include, ds, ratios, rows)
        _, _, accs = jax.lax.while_loop(cond, body, (jnp.int32(1), seen, accs))
        return [z for z, _ in accs]

    def row_zero(x):
        """Row 0 of ``x [R, n]`` as ``[n]`` (a masked sum: no slicing)."""
        return jnp.sum(jnp.where(row0, x, 0.0), axis=0)

    def actor_grads(i, blk, z) -> _Grads:
        """∇[−z ln π(aᵢ; sᵢ, θ_i) + l(sᵢ, θ_i)] from block 0's forward."""
        h, mu, _, probs = actor_outputs(i, blk)
        if spec.discrete:
            chosen = out_cols.astype(jnp.float32) == blk.action[:, None]
            d_log = (rm.indicator(chosen) - probs) / temperature
        else:
            d_log = (blk.action - mu) / sigma / sigma
        d_mu = -z * d_log + rm.penalty_slope(mu, pen_coef, pen_bound)
        d_mu = row_zero(jnp.where(out_mask, d_mu, 0.0))  # [A]
        d_h = jnp.zeros((1, h.shape[1]), jnp.float32)
        for a in range(out_size):
            d_mu_a = jnp.sum(jnp.where(out_index == a, d_mu, 0.0))
            d_h = d_h + d_mu_a * actor_ref.w2[i, :, a][None, :]
        d_h = d_h * rm.slope(row_zero(h)[None, :], act)  # [1, H]
        return _Grads(d_h, row_zero(h)[:, None] * d_mu[None, :], d_mu[None, :])

    def critic_grads(i, blk, z) -> _Grads:
        """∇[−z V̄(sᵢ; ν_i)] from block 0's hidden units."""
        h, _ = critic_value(i, blk.physical, cols["obs"])
        h = row_zero(h)[None, :]  # [1, H]
        d_h = -z * critic_ref.w2[i] * rm.slope(h, act)
        return _Grads(d_h, -z * h, jnp.full((1, 1), -z, jnp.float32))

    def step_rule(
        net_ref, tile, scalars, grads, grads_at_anchor, n, step_size, sample_row
    ):
        """Fixed point (Alg. 4) or θ − βg (Alg. 2) on the tiles in memory.

        As ``acerjax.acer.step_rules.FixedPointRule.update``: the fixed-point
        parameters are θ + (θ_next − θ); a constant learner keeps its
        fixed-point state. Two passes over the pieces: G′ = G + g and the
        sums, then (after the scalars are decided) θ*, G, G*, θ.
        """

        def accumulate(piece, sums):
            g_anchor = piece_grad(grads_at_anchor, piece, sample_row)
            grad_sum = load(net_ref, piece, GRAD_SUM)
            anchor_grad_sum = load(net_ref, piece, ANCHOR_GRAD_SUM)
            new = grad_sum + piece_grad(grads, piece, sample_row)
            new_anchor = anchor_grad_sum + g_anchor
            # A constant learner's sums stay as they are.
            store(net_ref, piece, GRAD_SUM, jnp.where(use_fp, new, grad_sum))
            store(
                net_ref,
                piece,
                ANCHOR_GRAD_SUM,
                jnp.where(use_fp, new_anchor, anchor_grad_sum),
            )
            return rm.add_sums(sums, g_anchor, anchor_grad_sum, new, new_anchor)

        sums = _for_each_piece(tile, accumulate, rm.FixedPointSums.zeros())
        new_scalars, m = rm.fixed_point_scalars(scalars, sums, fp_hp[n], **options)
        sync()

        def apply(piece, carry):
            params = load(net_ref, piece, PARAMS)
            anchor = load(net_ref, piece, ANCHOR)
            grad_sum = load(net_ref, piece, GRAD_SUM)
            anchor_grad_sum = load(net_ref, piece, ANCHOR_GRAD_SUM)
            fp_anchor, fp_sum, fp_anchor_sum, nxt = rm.fixed_point_leaf(
                m, anchor, grad_sum, anchor_grad_sum
            )
            sgd = params - step_size * piece_grad(grads, piece, sample_row)
            fp_params = params + (nxt - params)
            store(net_ref, piece, PARAMS, jnp.where(use_fp, fp_params, sgd))
            store(net_ref, piece, ANCHOR, jnp.where(use_fp, fp_anchor, anchor))
            store(net_ref, piece, GRAD_SUM, jnp.where(use_fp, fp_sum, grad_sum))
            store(
                net_ref,
                piece,
                ANCHOR_GRAD_SUM,
                jnp.where(use_fp, fp_anchor_sum, anchor_grad_sum),
            )
            return carry

        _for_each_piece(tile, apply, jnp.int32(0))
        sync()
        return rm.FixedPointScalars(
            *(
                jnp.where(use_fp, a, b)
                for a, b in zip(new_scalars, scalars, strict=True)
            )
        )

    def replay_step(j, carry):
        actor_scalars, critic_scalars = carry
        offset, truncation = offset_ref[j], trunc_ref[j]
        # Block 0 holds the sampled tuple; its forwards are evaluated again
        # where the gradients need them (nothing tile-sized is carried).
        sample = load_block(offset, 0)
        sample_row = (oldest + offset) % spec.capacity
        include, seen = rm.window_mask(
            sample.ended, rows, truncation, jnp.float32(0.0), strict_lower
        )

        def log_ratio(i):
            return actor_outputs(i, sample)[2] - sample.log_prob

        # --- actor: z at θ and θ* with the current critic ν.
        first = (
            include,
            seen,
            [critic_outputs(PARAMS, sample)],
            [log_ratio(PARAMS), log_ratio(ANCHOR)],
        )
        z_theta, z_anchor = window_coefficients(
            offset, truncation, first, [PARAMS], [PARAMS, ANCHOR]
        )
        actor_scalars = step_rule(
            actor_ref,
            actor_tiles,
            actor_scalars,
            actor_grads(PARAMS, sample, z_theta),
            actor_grads(ANCHOR, sample, z_anchor),
            0,
            hyper("actor_step_size"),
            sample_row,
        )
        # --- critic: z at ν and ν* with the updated actor θ′.
        first = (
            include,
            seen,
            [critic_outputs(PARAMS, sample), critic_outputs(ANCHOR, sample)],
            [log_ratio(PARAMS)],
        )
        z_nu, z_nu_anchor = window_coefficients(
            offset, truncation, first, [PARAMS, ANCHOR], [PARAMS]
        )
        critic_scalars = step_rule(
            critic_ref,
            critic_tiles,
            critic_scalars,
            critic_grads(PARAMS, sample, z_nu),
            critic_grads(ANCHOR, sample, z_nu_anchor),
            1,
            hyper("critic_step_size"),
            sample_row,
        )
        return actor_scalars, critic_scalars

    def read_scalars(n) -> rm.FixedPointScalars:
        return rm.FixedPointScalars(
            *(scalars_in[n, f] for f in range(len(rm.FixedPointScalars._fields)))
        )

    final = jax.lax.fori_loop(
        0, num_replays, replay_step, (read_scalars(0), read_scalars(1))
    )

    ok = jnp.bool_(True)
    for n, (net_ref, tile, scalars) in enumerate(
        ((actor_ref, actor_tiles, final[0]), (critic_ref, critic_tiles, final[1]))
    ):

        def faults(piece, acc, net_ref=net_ref):
            f, c = rm.fault_terms(*(load(net_ref, piece, i) for i in range(4)))
            return acc[0] + f, acc[1] + c

        zero = jnp.float32(0.0)
        ok = ok & rm.net_ok(*_for_each_piece(tile, faults, (zero, zero)), scalars)
        for f in range(NUM_SCALAR_SLOTS):
            value = scalars[f] if f < len(scalars) else scalars_in[n, f]
            scalars_out[n, f] = value
    ok_out[0] = rm.indicator(ok)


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
      hyper: ``[L, 32]`` float32, the numeric leaves named by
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
        compiler_params = plgpu.CompilerParams(num_warps=spec.num_warps, num_stages=1)
    outputs = pl.pallas_call(
        functools.partial(_kernel, spec, interpret),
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
