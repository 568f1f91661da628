"""Replay on a (learner, hidden chunk) grid: four short launches per replay step.

The learner's replay loop (``Learner.replay_loop``: a scan of
``acerjax.acer.replay_step.make_replay_step``) for a batch of learners. Each
network's hidden layer is cut into chunks of C units, and every launch has
one program per (learner, chunk): the work of one learner is spread over
several programs, and each program's tiles (``[O, C]``, ``[1, C]``,
``[C, A]``) are small enough for registers at any network width.

What needs a whole network (the outputs μ and V̄ sum over every hidden
unit; the fixed-point step's norms sum over every parameter) is passed
between launches as per-chunk partial sums in HBM (L2 at these sizes), and
every program of a learner adds the partials in the same order, so they
all reach the same value. Per replay step j:

1. actor coefficients ``(L, C_A)``: μ at θ, θ* and V̄ at ν on the window
   from the partials, z(θ, ν) and z(θ*, ν) (eq. 8); the actor's gradients
   g, g* at the sampled tuple for this program's chunk, and the chunk's
   part of the fixed-point sums.
2. actor step ``(L, C_A)``: FP_LOOP(g*, g) (Algorithm 3) or θ − βg on the
   chunk; then the chunk's partial μ at the new θ′ on window j (for step 3)
   and at θ′, θ*′ on window j + 1 (for the next step 1).
3. critic coefficients ``(L, C_C)``: z(θ′, ν), z(θ′, ν*) (eq. 9), the
   critic's gradients and the chunk's fixed-point sums.
4. critic step ``(L, C_C)``, then the chunk's partial V̄ at ν′, ν*′ on
   window j + 1.

Before step 0 two launches compute the partials of window 0. Window rows
are read straight from the database in blocks of R rows, up to row K (the
coefficients stop at the first episode end as well). The arithmetic is
:mod:`.replay_math`'s; only the order of the sums over hidden units and
parameters differs from the reference (chunk by chunk).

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

from acerjax.acer.config import AcerHParams
from acerjax.acer.networks import AcerNetworks
from acerjax.acer.policies import Policy, SoftmaxPolicy
from acerjax.acer.replay import ReplayBuffer
from acerjax.acer.replay_step import AgentState
from acerjax.kernels import replay_math as rm
from acerjax.kernels.replay import (
    HYPER_FIELDS,
    FusedReplaySpec,
    FusedState,
    WindowBlock,
    next_power_of_two,
)
from acerjax.kernels.replay_layout import (
    loop_inputs,
    one_learner,
    pack_agent,
    unpack_agent,
)

_NUM_FP_SCALARS = len(rm.FixedPointScalars._fields)
_NUM_SUM_SLOTS = 8  # FixedPointSums (5) padded to a power of two


@dataclasses.dataclass(frozen=True)
class ChunkedSpec(FusedReplaySpec):
    """:class:`~acerjax.kernels.replay.FusedReplaySpec` with chunked hidden layers.

    Attributes:
      chunk: C, hidden units per program (a power of two); hidden layers
        are padded to a multiple of C (160 stays 160 for C = 32).
    """

    chunk: int = 32

    def __post_init__(self):
        super().__post_init__()
        if next_power_of_two(self.chunk) != self.chunk:
            raise ValueError(f"chunk must be a power of two, got {self.chunk}")

    @property
    def actor_hidden_pad(self) -> int:
        return -(-self.actor_hidden // self.chunk) * self.chunk

    @property
    def critic_hidden_pad(self) -> int:
        return -(-self.critic_hidden // self.chunk) * self.chunk

    def num_chunks(self, critic: bool) -> int:
        hidden = self.critic_hidden_pad if critic else self.actor_hidden_pad
        return hidden // self.chunk

    @property
    def window_rows(self) -> int:
        """Rows of the partial-sum buffers: K_max + 1 rounded up to blocks."""
        return -(-(self.k_max + 1) // self.block_rows) * self.block_rows


def make_chunked_spec(
    networks: AcerNetworks,
    policy: Policy,
    *,
    k_max: int,
    capacity: int,
    num_steps: int,
    block_rows: int = 16,
    chunk: int = 32,
    num_warps: int = 4,
) -> ChunkedSpec:
    """The kernels' static spec for a learner's networks, policy and sizes."""
    return ChunkedSpec(
        observation_size=networks.observation_size,
        action_size=policy.output_size,
        discrete=isinstance(policy, SoftmaxPolicy),
        actor_hidden=networks.actor.hidden,
        critic_hidden=networks.critic.hidden,
        activation=networks.actor.activation,
        k_max=k_max,
        capacity=capacity,
        num_steps=num_steps,
        block_rows=block_rows,
        num_warps=num_warps,
        chunk=chunk,
    )


def _load_block(spec: ChunkedSpec, data_ref, meta_ref, offset, b) -> WindowBlock:
    """Block ``b`` of the window at logical ``offset``, gathered from the ring."""
    R, cols = spec.block_rows, spec.columns()
    oldest, size = meta_ref[0], meta_ref[1]
    rows = jax.lax.iota(jnp.int32, R)
    logical = offset + b * R + rows
    physical = (oldest + logical) % spec.capacity

    def columns(first, count, pad):
        # Clipped indices keep every access inside the row; masked to 0.
        cols2d = jax.lax.broadcasted_iota(jnp.int32, (R, pad), 1)
        index = first + jnp.minimum(cols2d, count - 1)
        return jnp.where(cols2d < count, data_ref[physical[:, None], index], 0.0)

    if spec.discrete:
        action = data_ref[physical, cols["action"]]
    else:
        action = columns(cols["action"], spec.action_size, spec.action_pad)
    terminated = data_ref[physical, cols["terminated"]] > 0.5
    truncated = data_ref[physical, cols["truncated"]] > 0.5
    newest = logical == size - 1
    obs_size, obs_pad = spec.observation_size, spec.obs_pad
    return WindowBlock(
        obs=columns(cols["obs"], obs_size, obs_pad),
        next_obs=columns(cols["next_obs"], obs_size, obs_pad),
        action=action,
        log_prob=data_ref[physical, cols["log_prob"]],
        reward=data_ref[physical, cols["reward"]],
        terminated=terminated,
        ended=terminated | truncated | newest | (logical >= size),
    )


def _chunk_index(critic: bool, chunk: int) -> tuple:
    """Indexers of this program's hidden chunk in (w1, b1, w2) of one point."""
    units = pl.ds(pl.program_id(1) * chunk, chunk)
    w2 = (slice(None), units) if critic else (units, slice(None))
    return ((slice(None), units), (slice(None), units), w2)


def _unit_mask(spec: ChunkedSpec, critic: bool) -> jax.Array:
    """``[1, C]``: the chunk's units that exist (padding is masked to 0)."""
    hidden = spec.critic_hidden if critic else spec.actor_hidden
    units = pl.program_id(1) * spec.chunk + jax.lax.broadcasted_iota(
        jnp.int32, (1, spec.chunk), 1
    )
    return units < hidden


def _read_chunk(spec, refs, point: int, critic: bool) -> tuple:
    """``(w1, b1, w2)`` of this program's chunk of one point from tile refs."""
    index = _chunk_index(critic, spec.chunk)
    return tuple(refs[n][(point, *index[n])] for n in range(3))


def _chunk_perceptron(chunk_tiles: tuple, b2_shape) -> rm.Perceptron:
    """The chunk as a perceptron with b2 = 0 (b2 is added once, to the sums)."""
    return rm.Perceptron(*chunk_tiles, jnp.zeros(b2_shape, jnp.float32))


def _hyper(hyper_ref, name):
    return hyper_ref[HYPER_FIELDS.index(name)]


def _write_partials(spec, critic, chunks, data_ref, meta_ref, offset, trunc, out_ref):
    """The chunk's partial μ (actor) or V̄ at s and s′ (critic) on a window.

    ``chunks``: one ``(w1, b1, w2)`` chunk per point; ``out_ref`` is the
    program's ``[P, W, A]`` (actor) or ``[P, 2, W]`` (critic) block. Blocks
    of rows are written while their first row is ≤ K; later rows are never
    read.
    """
    R = spec.block_rows
    mask = _unit_mask(spec, critic)
    act = spec.activation

    def cond(b):
        return b * R <= trunc

    def body(b):
        blk = _load_block(spec, data_ref, meta_ref, offset, b)
        rows = pl.ds(b * R, R)
        for p, tiles in enumerate(chunks):
            if critic:
                net = _chunk_perceptron(tiles, (1, 1))
                out_ref[p, 0, rows] = rm.critic_forward(net, blk.obs, act, mask)[1]
                out_ref[p, 1, rows] = rm.critic_forward(net, blk.next_obs, act, mask)[1]
            else:
                net = _chunk_perceptron(tiles, (1, spec.action_pad))
                out_ref[p, rows, :] = rm.actor_forward(net, blk.obs, act, mask)[1]
        return b + 1

    jax.lax.while_loop(cond, body, jnp.int32(0))


def _sum_chunks(part_ref, num_chunks: int, index: tuple) -> jax.Array:
    """Σ over chunks (in chunk order) of ``part_ref[c, *index]``."""
    total = part_ref[(0, *index)]
    for c in range(1, num_chunks):
        total = total + part_ref[(c, *index)]
    return total


def _partials_kernel(spec: ChunkedSpec, critic: bool, *refs):
    """Partial μ at (θ, θ*) or V̄ at (ν, ν*) of window ``step`` (before step 0)."""
    data_ref, meta_ref, offset_ref, trunc_ref, step_ref = refs[:5]
    tile_refs, out_ref = refs[5:9], refs[9]
    j = step_ref[0]
    chunks = [_read_chunk(spec, tile_refs, p, critic) for p in (0, 1)]
    _write_partials(
        spec, critic, chunks, data_ref, meta_ref, offset_ref[j], trunc_ref[j], out_ref
    )


def _coefficient_kernel(spec: ChunkedSpec, critic: bool, *refs):
    """Steps 1 and 3: z over the window, gradients and sums of this chunk.

    Actor (step 1): z(θ, ν), z(θ*, ν) from the partials of μ at (θ, θ*)
    and of V̄ at (ν, ν*); critic (step 3): z(θ′, ν), z(θ′, ν*) from the
    partials of μ at θ′.
    """
    data_ref, meta_ref, offset_ref, trunc_ref, hyper_ref, step_ref = refs[:6]
    tile_refs = refs[6:10]  # the network being stepped, [4, ...] points
    other_b2_ref = refs[10]  # b2 of the other network's points
    mu_ref, v_ref = refs[11:13]  # partials: [C_A, P, W, A], [C_C, 2, 2, W]
    grad_refs, sums_ref = refs[13:17], refs[17]
    R = spec.block_rows
    ca, cc = spec.num_chunks(False), spec.num_chunks(True)
    hyper = functools.partial(_hyper, hyper_ref)
    gamma, alpha = hyper("gamma"), hyper("alpha")
    log_b = jnp.log(hyper("b"))
    temperature, sigma = hyper("temperature"), hyper("sigma")
    j = step_ref[0]
    offset, truncation = offset_ref[j], trunc_ref[j]
    actor_b2 = other_b2_ref if critic else tile_refs[3]
    critic_b2 = tile_refs[3] if critic else other_b2_ref

    rows = jax.lax.iota(jnp.int32, R)
    lower = rows[:, None] >= rows[None, :]
    strict_lower = rows[:, None] > rows[None, :]
    row0 = jax.lax.broadcasted_iota(jnp.int32, (R, 1), 0) == 0
    out_cols = jax.lax.broadcasted_iota(jnp.int32, (1, spec.action_pad), 1)
    out_mask = out_cols < spec.action_size

    def log_prob(mu, blk):
        """``(ln π(a) [R], π [R, A] or None)``."""
        if spec.discrete:
            return rm.softmax_log_prob(mu, blk.action, out_mask, temperature)
        return rm.gaussian_log_prob(mu, blk.action, sigma, spec.action_size), None

    def mu_at(p, b):
        """μ at actor point p (θ, θ* or θ′) on block b, ``[R, A]``."""
        point = 0 if critic else p  # step 3's θ′ is point 0 of the new tiles
        part = _sum_chunks(mu_ref, ca, (p, pl.ds(b * R, R), slice(None)))
        return part + actor_b2[point]

    def delta(q, blk, b):
        """d_k = r_k + γ V̄(s′_k) − V̄(s_k) at ν_q (V̄(s′) = 0 if s′ is terminal)."""
        b2 = jnp.sum(critic_b2[q])
        v = _sum_chunks(v_ref, cc, (q, 0, pl.ds(b * R, R))) + b2
        v_next = _sum_chunks(v_ref, cc, (q, 1, pl.ds(b * R, R))) + b2
        return blk.reward + gamma * jnp.where(blk.terminated, 0.0, v_next) - v

    # Actor: pairs (ν, θ), (ν, θ*); critic: (ν, θ′), (ν*, θ′).
    pairs = ((0, 0), (1, 0)) if critic else ((0, 0), (0, 1))

    def cond(carry):
        b, seen, _ = carry
        return (b * R <= truncation) & (seen == 0.0)

    def body(carry):
        b, seen, accs = carry
        blk = _load_block(spec, data_ref, meta_ref, offset, b)
        k = b * R + rows
        include, seen = rm.window_mask(blk.ended, k, truncation, seen, strict_lower)
        ds = {q: delta(q, blk, b) for q in {q for q, _ in pairs}}
        ratios = {
            p: log_prob(mu_at(p, b), blk)[0] - blk.log_prob
            for p in {p for _, p in pairs}
        }
        accs = tuple(
            rm.coefficient_block(
                acc,
                ds[q],
                ratios[p],
                include,
                k.astype(jnp.float32),
                alpha=alpha,
                log_b=log_b,
                lower=lower,
            )
            for acc, (q, p) in zip(accs, pairs, strict=True)
        )
        return b + 1, seen, accs

    zero = jnp.float32(0.0)
    init = (jnp.int32(0), zero, tuple((zero, zero) for _ in pairs))
    _, _, accs = jax.lax.while_loop(cond, body, init)
    zs = [z for z, _ in accs]

    # The gradients at the sampled tuple (row 0 of block 0), this chunk.
    sample = _load_block(spec, data_ref, meta_ref, offset, 0)
    x = sample.obs
    index = _chunk_index(critic, spec.chunk)
    mask = _unit_mask(spec, critic)
    grads = []
    for g in (0, 1):  # at the current point, then at the anchor
        tiles = _read_chunk(spec, tile_refs, g, critic)
        if critic:
            net = _chunk_perceptron(tiles, (1, 1))
            h, _ = rm.critic_forward(net, x, spec.activation, mask)
            d_out = jnp.where(row0, -zs[g], 0.0)  # [R, 1]
            grad = rm.critic_backward(net, x, h, d_out, spec.activation)
        else:
            net = _chunk_perceptron(tiles, (1, spec.action_pad))
            h, _ = rm.actor_forward(net, x, spec.activation, mask)
            mu = mu_at(g, 0)
            _, probs = log_prob(mu, sample)
            if spec.discrete:
                chosen = out_cols.astype(jnp.float32) == sample.action[:, None]
                d_log = (rm.indicator(chosen) - probs) / temperature
            else:
                d_log = (sample.action - mu) / sigma / sigma
            d_mu = -zs[g] * d_log + rm.penalty_slope(
                mu, hyper("penalty_coef"), hyper("penalty_bound")
            )
            d_out = jnp.where(row0 & out_mask, d_mu, 0.0)  # [R, A]
            grad = rm.actor_backward(net, x, h, d_out, spec.activation)
        for n in range(3):
            grad_refs[n][(g, *index[n])] = grad[n]
        grad_refs[3][g] = grad.b2  # the same value in every chunk's program
        grads.append(grad)

    # This chunk's part of the fixed-point sums; chunk 0 adds b2's.
    first = pl.program_id(1) == 0
    sums = rm.fixed_point_sums(
        _read_chunk(spec, tile_refs, 2, critic),
        _read_chunk(spec, tile_refs, 3, critic),
        tuple(grads[0][:3]),
        tuple(grads[1][:3]),
    )
    b2_sums = rm.fixed_point_sums(
        (tile_refs[3][2],), (tile_refs[3][3],), (grads[0].b2,), (grads[1].b2,)
    )
    for f, (a, b) in enumerate(zip(sums, b2_sums, strict=True)):
        sums_ref[f] = a + jnp.where(first, b, 0.0)


def _step_kernel(spec: ChunkedSpec, critic: bool, *refs):
    """Steps 2 and 4: the step rule on this chunk, then the next partials.

    In place: the tiles' outputs alias their inputs, and each program reads
    and writes only its own chunk (chunk 0 also b2). The scalars have two
    slots, read from slot j mod 2 and written to the other by every
    program alike, so no program reads a slot another may have written.
    """
    data_ref, meta_ref, offset_ref, trunc_ref, hyper_ref, step_ref = refs[:6]
    tiles_in, grad_refs, sums_ref, scalars_in = refs[6:10], refs[10:14], *refs[14:16]
    tiles_out, scalars_out = refs[16:20], refs[20]
    part_refs = refs[21:]  # actor: (window j at θ′, window j+1); critic: (j+1,)
    name = "critic" if critic else "actor"
    hyper = functools.partial(_hyper, hyper_ref)
    hp = rm.FixedPointLeaves(
        *(hyper(f"{name}_{f}") for f in rm.FixedPointLeaves._fields)
    )
    use_fp = hyper("use_fixed_point") > 0.5
    step_size = hyper(f"{name}_step_size")
    j = step_ref[0]
    active = j < meta_ref[2]
    read, write = j % 2, 1 - j % 2
    old = rm.FixedPointScalars(*(scalars_in[read, f] for f in range(_NUM_FP_SCALARS)))
    sums = rm.FixedPointSums(
        *(
            _sum_chunks(sums_ref, spec.num_chunks(critic), (f,))
            for f in range(len(rm.FixedPointSums._fields))
        )
    )
    scalars, mv = rm.fixed_point_scalars(old, sums, hp)

    def move(piece_in, piece_grads):
        """(θ, θ*, G, G*) of a piece after the step; inactive: unchanged."""
        points = tuple(tuple(leaf) for leaf in piece_in)
        g, g_anchor = piece_grads
        fp_points = rm.fixed_point_tiles(*points[1:], g, g_anchor, mv)
        new = rm.step_rule_tiles(points, fp_points, g, step_size, use_fp)
        return [
            tuple(
                jnp.where(active, a, b) for a, b in zip(new[i], points[i], strict=True)
            )
            for i in range(4)
        ]

    index = _chunk_index(critic, spec.chunk)
    chunk_in = [_read_chunk(spec, tiles_in, i, critic) for i in range(4)]
    chunk_grads = [_read_chunk(spec, grad_refs, g, critic) for g in (0, 1)]
    new_chunk = move(chunk_in, chunk_grads)
    for i in range(4):
        for n in range(3):
            tiles_out[n][(i, *index[n])] = new_chunk[i][n]

    @pl.when(pl.program_id(1) == 0)
    def _():
        b2_in = [(tiles_in[3][i],) for i in range(4)]
        new_b2 = move(b2_in, [(grad_refs[3][g],) for g in (0, 1)])
        for i in range(4):
            tiles_out[3][i] = new_b2[i][0]

    for f in range(scalars_in.shape[1]):
        value = scalars_in[read, f]
        if f < _NUM_FP_SCALARS:
            value = jnp.where(active & use_fp, scalars[f], value)
        scalars_out[write, f] = value

    # The partial sums the next launches need, from the new chunk.
    nxt = jnp.minimum(j + 1, spec.num_steps - 1)
    window = (data_ref, meta_ref)
    if critic:
        (next_ref,) = part_refs
        _write_partials(
            spec,
            True,
            new_chunk[:2],
            *window,
            offset_ref[nxt],
            trunc_ref[nxt],
            next_ref,
        )
    else:
        now_ref, next_ref = part_refs
        _write_partials(
            spec, False, new_chunk[:1], *window, offset_ref[j], trunc_ref[j], now_ref
        )
        _write_partials(
            spec,
            False,
            new_chunk[:2],
            *window,
            offset_ref[nxt],
            trunc_ref[nxt],
            next_ref,
        )


def _learner_block(shape) -> pl.BlockSpec:
    """The learner's whole block of an ``[L, ...]`` array, for every chunk."""
    rest = tuple(shape[1:])
    return pl.BlockSpec((None, *rest), lambda learner, c: (learner,) + (0,) * len(rest))


def _chunk_block(shape) -> pl.BlockSpec:
    """The (learner, chunk) program's own block of an ``[L, C, ...]`` array."""
    rest = tuple(shape[2:])
    return pl.BlockSpec(
        (None, None, *rest), lambda learner, c: (learner, c) + (0,) * len(rest)
    )


def _shared_block(shape) -> pl.BlockSpec:
    """An array every program reads whole."""
    return pl.BlockSpec(tuple(shape), lambda learner, c: (0,) * len(shape))


def _call(kernel, name, spec, grid, inputs, outputs, interpret, aliases=None):
    """``pallas_call`` on ``grid``; ``outputs``: ``[(shape, per_chunk)]``."""
    compiler_params = None
    if not interpret:
        from jax.experimental.pallas import triton as plgpu

        compiler_params = plgpu.CompilerParams(num_warps=spec.num_warps, num_stages=1)
    in_specs = [
        _shared_block(x.shape) if x.ndim == 1 else _learner_block(x.shape)
        for x in inputs
    ]
    out_specs = [
        _chunk_block(s.shape) if per_chunk else _learner_block(s.shape)
        for s, per_chunk in outputs
    ]
    return pl.pallas_call(
        kernel,
        grid=grid,
        in_specs=in_specs,
        out_specs=out_specs,
        out_shape=[s for s, _ in outputs],
        input_output_aliases=aliases or {},
        interpret=interpret,
        compiler_params=compiler_params,
        name=name,
    )(*inputs)


class ChunkedState(NamedTuple):
    """The replay loop's carry.

    ``actor``, ``critic``: :class:`~acerjax.kernels.replay_math.Perceptron`
    leaves ``[L, 4, ...]`` (θ, θ*, G, G*; hidden padded to chunks);
    ``actor_scalars``, ``critic_scalars``: ``[L, 2, 16]``, the scalars in
    slot j mod 2 before replay step j; ``mu``: partial μ at
    (θ, θ*) on the next window ``[L, C_A, 2, W, A]``; ``v``: partial V̄ at
    (ν, ν*) on its s and s′ ``[L, C_C, 2, 2, W]``.
    """

    actor: rm.Perceptron
    critic: rm.Perceptron
    actor_scalars: jax.Array
    critic_scalars: jax.Array
    mu: jax.Array
    v: jax.Array


def _f32(shape) -> jax.ShapeDtypeStruct:
    return jax.ShapeDtypeStruct(tuple(shape), jnp.float32)


def _mu_shape(spec: ChunkedSpec, num_learners: int, points: int):
    """Partial μ at ``points`` actor points: ``[L, C_A, points, W, A]``."""
    shape = (spec.num_chunks(False), points, spec.window_rows, spec.action_pad)
    return _f32((num_learners, *shape))


def _v_shape(spec: ChunkedSpec, num_learners: int):
    """Partial V̄ at (ν, ν*) on s and s′: ``[L, C_C, 2, 2, W]``."""
    return _f32((num_learners, spec.num_chunks(True), 2, 2, spec.window_rows))


def window_partials(spec, tiles, critic, window, step, *, interpret=False):
    """Partial μ at (θ, θ*) or V̄ at (ν, ν*) on window ``step`` (one launch)."""
    num_learners = tiles.w1.shape[0]
    shape = _v_shape(spec, num_learners) if critic else _mu_shape(spec, num_learners, 2)
    (out,) = _call(
        functools.partial(_partials_kernel, spec, critic),
        "replay_partials",
        spec,
        (num_learners, spec.num_chunks(critic)),
        (*window, step, *tiles),
        [(shape, True)],
        interpret,
    )
    return out


def replay_step_chunked(
    spec: ChunkedSpec,
    state: ChunkedState,
    window: tuple,
    hyper: jax.Array,
    step: jax.Array,
    *,
    interpret: bool = False,
) -> ChunkedState:
    """Replay step ``step`` (``int32 [1]``) of every learner: four launches.

    ``window`` = ``(data [L, N, D], meta [L, 4], offsets [L, S], truncations
    [L, S])`` as for :func:`acerjax.kernels.replay.fused_replay`; ``hyper``
    ``[L, 64]``. Learner l runs the step iff ``step < ν_l`` (``meta[l, 2]``).
    """
    num_learners = hyper.shape[0]
    head = (*window, hyper, step)
    new = {}
    mu_now = state.mu
    for critic in (False, True):
        name = "critic" if critic else "actor"
        tiles = state.critic if critic else state.actor
        scalars = state.critic_scalars if critic else state.actor_scalars
        other_b2 = new["actor"].b2 if critic else state.critic.b2
        grid = (num_learners, spec.num_chunks(critic))
        grad_shapes = [_f32((x.shape[0], 2, *x.shape[2:])) for x in tiles]
        *grads, sums = _call(
            functools.partial(_coefficient_kernel, spec, critic),
            f"replay_{name}_coefficients",
            spec,
            grid,
            (*head, *tiles, other_b2, mu_now, state.v),
            [(s, False) for s in grad_shapes]
            + [(_f32((num_learners, grid[1], _NUM_SUM_SLOTS)), True)],
            interpret,
        )
        if critic:  # V̄ at (ν′, ν*′) on the next window
            parts = [(_v_shape(spec, num_learners), True)]
        else:  # μ at θ′ on this window, at (θ′, θ*′) on the next
            parts = [
                (_mu_shape(spec, num_learners, 1), True),
                (_mu_shape(spec, num_learners, 2), True),
            ]
        out = _call(
            functools.partial(_step_kernel, spec, critic),
            f"replay_{name}_step",
            spec,
            grid,
            (*head, *tiles, *grads, sums, scalars),
            [(_f32(x.shape), False) for x in (*tiles, scalars)] + parts,
            interpret,
            aliases={6 + i: i for i in range(4)} | {15: 4},
        )
        new[name] = rm.Perceptron(*out[:4])
        new[f"{name}_scalars"] = out[4]
        if critic:
            new["v"] = out[5]
        else:
            mu_now, new["mu"] = out[5], out[6]
    return ChunkedState(**new)


def _learner_ok(actor, critic, actor_scalars, critic_scalars) -> jax.Array:
    """The learner's fault test (``all_finite`` and ``state_ok``), unbatched."""

    def net(tiles, scalars):
        points = [rm.Perceptron(*(leaf[i] for leaf in tiles)) for i in range(4)]
        return rm.NetState(*points, rm.FixedPointScalars(*scalars[:_NUM_FP_SCALARS]))

    return rm.net_ok(net(actor, actor_scalars)) & rm.net_ok(net(critic, critic_scalars))


def chunked_replay_loop(
    spec: ChunkedSpec,
    networks: AcerNetworks,
    agents: AgentState,
    buffers: ReplayBuffer,
    bits: jax.Array,
    num_replays: jax.Array,
    hparams: AcerHParams,
    *,
    interpret: bool = False,
) -> tuple[AgentState, jax.Array]:
    """ν replay steps of every learner, as ``vmap(Learner.replay_loop)``.

    The drop-in of :func:`acerjax.kernels.replay_layout.fused_replay_loop`
    (same arguments and results): (i, K) of every step drawn from ``bits``
    ``[L, S, 2]`` as the reference does, replay step j of learner l run iff
    j < ``num_replays[l]``. ``spec`` from :func:`make_chunked_spec`.

    Returns:
      ``(agents, ok [L])``, ``ok`` the learner's fault test of the new state.
    """
    hyper, meta, offsets, truncations = loop_inputs(
        spec, buffers, bits, num_replays, hparams
    )
    num_steps = bits.shape[1]
    window = (buffers.data, meta, offsets, truncations)
    fused = jax.vmap(lambda a: pack_agent(spec, networks, a))(agents)
    first = jnp.zeros((1,), jnp.int32)
    state = ChunkedState(
        fused.actor,
        fused.critic,
        jnp.stack([fused.scalars[:, 0]] * 2, axis=1),
        jnp.stack([fused.scalars[:, 1]] * 2, axis=1),
        window_partials(spec, fused.actor, False, window, first, interpret=interpret),
        window_partials(spec, fused.critic, True, window, first, interpret=interpret),
    )

    def body(j, state):
        step = jnp.reshape(j, (1,)).astype(jnp.int32)
        return replay_step_chunked(
            spec, state, window, hyper, step, interpret=interpret
        )

    state = jax.lax.fori_loop(0, num_steps, body, state)
    slot = num_steps % 2
    actor_scalars = state.actor_scalars[:, slot]
    critic_scalars = state.critic_scalars[:, slot]
    ok = jax.vmap(_learner_ok)(state.actor, state.critic, actor_scalars, critic_scalars)
    scalars = jnp.stack([actor_scalars, critic_scalars], axis=1)
    fused = FusedState(state.actor, state.critic, scalars)
    new_agents = jax.vmap(lambda f, a: unpack_agent(networks, f, a))(fused, agents)
    return new_agents, ok


def chunked_replay_one(
    spec: ChunkedSpec,
    networks: AcerNetworks,
    agent: AgentState,
    buffer: ReplayBuffer,
    bits: jax.Array,
    num_replays: jax.Array,
    hparams: AcerHParams,
    *,
    interpret: bool = False,
) -> tuple[AgentState, jax.Array]:
    """:func:`chunked_replay_loop` for one learner (unbatched), for use under ``vmap``.

    Vmapping a ``pallas_call`` adds a grid axis, so a batch of learners
    still shares each launch. ``bits`` is ``[S, 2]``, ``num_replays`` a
    scalar; returns ``(agent, ok)`` with ``ok`` a bool scalar.
    """
    args = (agent, buffer, bits, num_replays, hparams)
    return one_learner(chunked_replay_loop, spec, networks, *args, interpret=interpret)
