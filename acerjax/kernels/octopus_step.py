"""One octopus-arm control step for a batch of arms in one Pallas kernel.

Fuses :func:`acerjax.envs.octopus.physics.physics_step` — 25 RK4 substeps of
h = 0.2, 4 force evaluations each (muscles, pressure, drag, gravity/buoyancy,
repulsion), activations held — into a single launch; the XLA reference runs
one loop iteration (several kernels) per substep. Same signature and the same
arithmetic as the reference, term by term; only the order of the repulsion sum
differs.

Grid: ``cdiv(B, block_arms)`` programs, each stepping ``block_arms`` arms
(default 1). Layout inside a program: node vectors ``[block_arms, 32]`` (the
22 nodes in the public order U0…U10, L0…L10 on the last, lane axis, padded to
a power of two for Triton) and pair matrices ``[block_arms, 32, 32]``.
Resident across all 100 force evaluations: positions and velocities (4 node
vectors, registers), the RK4 stages, the held activations and every
coefficient (loaded once). HBM traffic per arm and control step: the state
read and written once (2 × 88 values), 30 activations, a 19 × 32 coefficient
table and a 9 × 32 index table shared by all arms.

Neighbour access without slicing (Triton lowers no slices of loaded values),
16 reads per force evaluation (proximal, partner and anti-diagonal neighbours
of the state; the link and pressure forces moved to their other node): the
program stores the node vectors to its own rows of a scratch output (L1/L2
resident), passes a block barrier and loads them back at the neighbours'
indices — two barriers per force evaluation. Chosen over one-hot select-sums
in registers because the deviceless H100 compile (float32, 1 arm × 4 warps)
gives 1378 PTX instructions, 15 barriers and 80 shuffles against 2890, 78 and
720, with no spills either way.

Repulsion is evaluated on the full 32 × 32 pair matrix (each unordered pair
twice, once from either side), masked to the 22 real nodes; ``exp``/``log``
only run when some pair of the block is closer than the threshold (the arm
almost never is).

Budget per arm and force evaluation, as executed (padding included):
pair distances ≈ 6 · 32² ≈ 6 k flops (+ ≈ 40 · 32² in ``exp``/``log`` when
repulsion is active), muscles, pressure and drag ≈ 150 · 32 ≈ 5 k, and the
neighbour reads (16 loads of 32 from L1/L2, no arithmetic); × 100 per control
step ≈ 1.1 MFLOP per arm, ≈ 5 with repulsion active (``work_per_step``
assumes it off). HBM traffic per control step and arm ≈ 1.5 kB
(float32): the kernel is latency bound at small batches and compute bound at
large ones, never memory bound.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jax.experimental import pallas as pl
from jax.experimental.pallas import triton as plgpu

from acerjax.envs.octopus import constants
from acerjax.envs.octopus.physics import (
    _coefficients,
    _compute_dtype,
    _physical,
)
from acerjax.envs.octopus.structs import OctopusParams, validate_params

_NP = 32  # nodes padded to a power of two (Triton block sizes)
_N = constants.N_NODES
_K = constants.N_COMPARTMENTS


def _upper(k):
    return k


def _lower(k):
    return constants.N_PAIRS + k


def _node_tables() -> np.ndarray:
    """Static index tables ``[9, 32]`` int32 (−1 = none), node n in public order.

    Rows: proximal neighbour (U_k → U_{k−1}, L_k → L_{k−1}), distal neighbour,
    partner (U_k ↔ L_k), anti-diagonal (L_{k+1} → U_k), diagonal
    (U_k → L_{k+1}), the activation index of the longitudinal muscle ending at
    n (dorsal for U, ventral for L) and of the transverse muscle at n, the free
    mask (1 off the base) and the "is a lower node" mask.
    """
    t = np.full((len(_INDEX_ROWS), _NP), -1, np.int32)
    row = {name: i for i, name in enumerate(_INDEX_ROWS)}
    for k in range(1, constants.N_PAIRS):
        for node, prev in ((_upper(k), _upper(k - 1)), (_lower(k), _lower(k - 1))):
            t[row["prox"], node] = prev
            t[row["next"], prev] = node
        t[row["act_long"], _upper(k)] = 3 * (k - 1)  # dorsal of compartment k − 1
        t[row["act_long"], _lower(k)] = 3 * (k - 1) + 2  # ventral
        t[row["act_trans"], _upper(k)] = 3 * (k - 1) + 1
        t[row["act_trans"], _lower(k)] = 3 * (k - 1) + 1
    for k in range(constants.N_PAIRS):
        t[row["partner"], _upper(k)] = _lower(k)
        t[row["partner"], _lower(k)] = _upper(k)
    for k in range(_K):
        t[row["antidiag"], _lower(k + 1)] = _upper(k)
        t[row["diag"], _upper(k)] = _lower(k + 1)
    t[row["free"]] = 0
    t[row["free"], :_N] = constants.FREE_MASK.reshape(-1)
    t[row["lower"]] = 0
    t[row["lower"], _lower(0) : _N] = 1
    return t


_INDEX_ROWS = (
    "prox",
    "next",
    "partner",
    "antidiag",
    "diag",
    "act_long",
    "act_trans",
    "free",
    "lower",
)
_IX = {name: i for i, name in enumerate(_INDEX_ROWS)}
_TABLES = _node_tables()

# Coefficient table rows: per-node values, then scalars broadcast over the row.
_COEF_ROWS = (
    "rest_long",  # longitudinal muscle ending at n (n distal), 1 where none
    "ka_long",
    "kp_long",
    "kd_long",
    "rest_trans",  # transverse muscle at n (U_k and L_k, k ≥ 1), 1 where none
    "ka_trans",
    "kp_trans",
    "kd_trans",
    "area0",  # |A0| of compartment k at L_{k+1}, 1 where none
    "gravity_force",  # g m per node
    "inv_masses",  # 1/m per node (1 at base and padding)
    "min_length",
    "pressure",
    "mu_t",
    "mu_perp",
    "surface",
    "rep_c",
    "rep_p",
    "rep_d",
)
_CX = {name: i for i, name in enumerate(_COEF_ROWS)}
# Rows of the scratch output: x, y, vx, vy, then the proximal link force and
# the pressure forces r1, r2 (x and y each).
_SCRATCH_ROWS = 10


def _spread(values: jax.Array, nodes: np.ndarray, fill: float) -> jax.Array:
    """``[32]`` row with ``values[i]`` at node ``nodes[i]`` and ``fill`` elsewhere.

    A gather with constant indices (XLA fuses every row into one loop).
    """
    source = np.full(_NP, values.size, np.int32)
    source[nodes] = np.arange(values.size)
    padded = jnp.concatenate([values.reshape(-1), jnp.full((1,), fill, values.dtype)])
    return padded[source]


def coefficient_table(params: OctopusParams, dtype) -> jax.Array:
    """The reference's per-step coefficients laid out per node, ``[19, 32]``.

    Computed by the reference's own ``_coefficients`` (the same rounding), then
    placed at the node that uses them (see ``_COEF_ROWS``).
    """
    coef = _coefficients(_physical(params, dtype))
    k = np.arange(1, constants.N_PAIRS)
    distal = np.concatenate([_upper(k), _lower(k)])  # [2, 10] row-major order
    comp_at = _lower(k)  # compartment k − 1 at L_k
    nodes = np.arange(_N)
    rows = {
        "rest_long": _spread(coef.rest_long, distal, 1.0),
        "ka_long": _spread(coef.ka_long, distal, 0.0),
        "kp_long": _spread(coef.kp_long, distal, 0.0),
        "kd_long": _spread(coef.kd_long, distal, 0.0),
        "rest_trans": _spread(jnp.tile(coef.rest_trans, 2), distal, 1.0),
        "ka_trans": _spread(jnp.tile(coef.ka_trans, 2), distal, 0.0),
        "kp_trans": _spread(jnp.tile(coef.kp_trans, 2), distal, 0.0),
        "kd_trans": _spread(jnp.tile(coef.kd_trans, 2), distal, 0.0),
        "area0": _spread(coef.area0, comp_at, 1.0),
        "gravity_force": _spread(coef.gravity_force, nodes, 0.0),
        "inv_masses": _spread(coef.inv_masses, nodes, 1.0),
    }
    for name in _COEF_ROWS[len(rows) :]:
        rows[name] = jnp.full((_NP,), getattr(coef, name), dtype)
    return jnp.stack([rows[name] for name in _COEF_ROWS])


def work_per_step(n_arms: int, dtype) -> dict[str, float]:
    """Arithmetic and HBM bytes of one control step of ``n_arms`` arms.

    An estimate from the kernel's structure (padding included, repulsion's
    ``exp``/``log`` off, neighbour reads not counted): per force evaluation
    6 · 32² for the pair distances and ≈ 150 · 32 for muscles, pressure and
    drag; 100 evaluations. Bytes: the state read and written, the activations
    (the scratch rows stay in L1/L2).
    """
    per_evaluation = 6 * _NP**2 + 150 * _NP
    itemsize = jnp.dtype(dtype).itemsize
    state = 2 * _N * 2  # positions and velocities
    return {
        "flops": float(n_arms * 4 * 25 * per_evaluation),
        "bytes": float(n_arms * (2 * state + constants.ACTION_DIM) * itemsize),
    }


def _safe_unit(ex, ey):
    """``(|e|, e/|e|)`` with ``unit(0) = 0``, as in the reference."""
    length = jnp.sqrt(ex * ex + ey * ey)
    nonzero = length > 0
    inv = jnp.where(nonzero, 1.0 / jnp.where(nonzero, length, 1.0), 0.0)
    return length, ex * inv, ey * inv


def _tension(min_length, length, nx, ny, dvx, dvy, alpha, rest, ka, kp, kd):
    """Muscle tension, the reference's ``_muscle_tension`` term by term."""
    lam = length / rest
    elastic = jnp.where(lam > min_length, (ka * alpha + kp) * (lam - min_length), 0.0)
    return elastic + (dvx * nx + dvy * ny) * kd


def _kernel(
    coef_ref,
    index_ref,
    act_ref,
    pos_ref,
    vel_ref,
    pos_out_ref,
    vel_out_ref,
    scratch_ref,
    *,
    n_arms: int,
    block: int,
    n_substeps: int,
    dt: float,
    interpret: bool,
):
    """Step ``block`` arms: load, 25 RK4 substeps in registers, store."""
    dtype = pos_ref.dtype
    first = pl.program_id(0) * block
    arm = first + lax.broadcasted_iota(jnp.int32, (block, 1), 0)
    node = lax.broadcasted_iota(jnp.int32, (1, _NP), 1)
    arm_ok = arm < n_arms
    in_range = arm_ok & (node < _N)
    # The state is read and written as [block, 32] slices, masked to the
    # arms and nodes that exist (masked lanes touch no memory).
    block_nodes = (pl.ds(first, block), pl.ds(jnp.int32(0), _NP))

    def index_row(name):  # [1, 32] int32
        return index_ref[_IX[name], :][None, :]

    def coef_row(name):  # [1, 32]
        return coef_ref[_CX[name], :][None, :]

    def coef_scalar(name):
        return coef_ref[_CX[name], 0]

    # Neighbour access: the node vectors are stored to this program's rows of
    # ``scratch_ref`` (L1/L2), a block barrier, then read back at the
    # neighbours' indices. Two barriers per force evaluation also order each
    # row's reads before its next write.
    # The scratch has a row for every arm of the grid (padded arms included),
    # so it needs no arm masks and no clamped (repeated) arm indices.

    def share(values):  # {row: [b, 32]}
        for row, v in values.items():
            plgpu.store(scratch_ref.at[arm, jnp.int32(row), node], v)
        if not interpret:  # interpret mode runs the program sequentially
            plgpu.debug_barrier()

    def take(row, table):  # scratch row ``row`` at the table's indices (0: none)
        t = index_row(table)
        return plgpu.load(
            scratch_ref.at[arm, jnp.int32(row), jnp.maximum(t, 0)],
            mask=t >= 0,
            other=0.0,
        )

    def pair_differences(v):  # [b, 32] → [b, 32, 32]: v_i − v_j
        return v[:, :, None] - v[:, None, :]

    def load_state(ref, c):
        return plgpu.load(ref.at[*block_nodes, jnp.int32(c)], mask=in_range, other=0.0)

    def load_activation(name):
        # A gather: indices clamped so that masked lanes still point inside.
        table = index_row(name)
        ok = arm_ok & (table >= 0)
        arm_c, table_c = jnp.minimum(arm, n_arms - 1), jnp.maximum(table, 0)
        a = plgpu.load(act_ref.at[arm_c, table_c], mask=ok, other=0.0)
        return jnp.clip(a, 0.0, 1.0)  # as physics_step clamps them

    free = index_row("free") > 0
    lower = index_row("lower") > 0
    has_prev = index_row("prox") >= 0
    has_next = index_row("next") >= 0
    has_trans = index_row("act_trans") >= 0
    has_comp = index_row("antidiag") >= 0  # compartment k lives at L_{k+1}
    i = lax.broadcasted_iota(jnp.int32, (_NP, _NP), 0)
    j = lax.broadcasted_iota(jnp.int32, (_NP, _NP), 1)
    pair_ok = ((i < _N) & (j < _N) & (i != j))[None]  # [1, 32, 32]

    act_long, act_trans = load_activation("act_long"), load_activation("act_trans")
    rest_long, ka_long = coef_row("rest_long"), coef_row("ka_long")
    kp_long, kd_long = coef_row("kp_long"), coef_row("kd_long")
    rest_trans, ka_trans = coef_row("rest_trans"), coef_row("ka_trans")
    kp_trans, kd_trans = coef_row("kp_trans"), coef_row("kd_trans")
    area0, gravity_force = coef_row("area0"), coef_row("gravity_force")
    inv_masses = coef_row("inv_masses")
    min_length, pressure = coef_scalar("min_length"), coef_scalar("pressure")
    mu_t, mu_perp = coef_scalar("mu_t"), coef_scalar("mu_perp")
    surface, rep_c = coef_scalar("surface"), coef_scalar("rep_c")
    rep_p, rep_d = coef_scalar("rep_p"), coef_scalar("rep_d")

    def accelerations(x, y, vx, vy):
        """The reference's ``_accelerations`` on ``[b, 32]`` node vectors."""
        share({0: x, 1: y, 2: vx, 3: vy})
        xp, yp = take(0, "prox"), take(1, "prox")
        vxp, vyp = take(2, "prox"), take(3, "prox")
        xq, yq = take(0, "partner"), take(1, "partner")
        vxq, vyq = take(2, "partner"), take(3, "partner")
        xd, yd = take(0, "antidiag"), take(1, "antidiag")

        # Longitudinal link prox(n) → n, kept at its distal node n.
        l_len, l_nx, l_ny = _safe_unit(x - xp, y - yp)
        t_long = _tension(
            min_length,
            l_len,
            l_nx,
            l_ny,
            vxp - vx,
            vyp - vy,
            act_long,
            rest_long,
            ka_long,
            kp_long,
            kd_long,
        )
        f_long_x, f_long_y = t_long * l_nx, t_long * l_ny  # on the proximal node

        # Transverse muscle evaluated from both ends (to the partner): on L
        # every factor is the U side's negated exactly, so T is the same and
        # T·n the reaction.
        t_len, t_nx, t_ny = _safe_unit(xq - x, yq - y)
        t_trans = _tension(
            min_length,
            t_len,
            t_nx,
            t_ny,
            vx - vxq,
            vy - vyq,
            act_trans,
            rest_trans,
            ka_trans,
            kp_trans,
            kd_trans,
        )
        trans_x = jnp.where(has_trans, t_trans * t_nx, 0.0)
        trans_y = jnp.where(has_trans, t_trans * t_ny, 0.0)

        # Pressure of compartment k at tv = L_{k+1}: d = U_k (anti-diagonal),
        # dt = U_{k+1} (partner), v = L_k (proximal).
        d2x, d2y = x - xd, y - yd  # tv − d
        d1x, d1y = xq - xp, yq - yp  # dt − v
        area = 0.5 * (d2x * d1y - d2y * d1x)
        q = pressure * (jnp.abs(area) - area0)
        p = jnp.where(
            has_comp, jnp.sign(area) * jnp.sign(q) * jnp.sqrt(jnp.abs(q)), 0.0
        )
        r1x, r1y = p * d1y, -p * d1x  # + on d, − on tv
        r2x, r2y = p * d2y, -p * d2x  # + on dt, − on v

        # Axial water drag on the distal node of each longitudinal link.
        v_tan = vx * l_nx + vy * l_ny
        per_x, per_y = vx - v_tan * l_nx, vy - v_tan * l_ny
        v_per = jnp.sqrt(per_x * per_x + per_y * per_y)
        drag_tan = -mu_t * jnp.abs(v_tan) * v_tan
        drag_x = drag_tan * l_nx - mu_perp * v_per * per_x
        drag_y = drag_tan * l_ny - mu_perp * v_per * per_y

        # Repulsion over the pair matrix: force on i from j.
        rx, ry = pair_differences(x), pair_differences(y)
        d2 = rx * rx + ry * ry
        close = pair_ok & (d2 < rep_d * rep_d) & (d2 > 0)

        def repulsion(_):
            log_d2 = jnp.log(jnp.where(close, d2, 1.0))
            mag = jnp.where(close, rep_c * jnp.exp(-0.5 * (rep_p + 1.0) * log_d2), 0.0)
            return jnp.sum(mag * rx, axis=2), jnp.sum(mag * ry, axis=2)

        def no_repulsion(_):
            return jnp.zeros_like(x), jnp.zeros_like(y)

        any_close = jnp.sum(close.astype(jnp.int32)) > 0
        rep_x, rep_y = lax.cond(any_close, repulsion, no_repulsion, None)

        # Proximal share (node j, link j → next(j)): the link force, and the
        # pressure of compartment j (U_j: +r1 from L_{j+1}; L_j: −r2, which
        # lives at next(L_j) = L_{j+1} and travels with the link force).
        w_x = jnp.where(lower, f_long_x + -r2x, f_long_x)
        w_y = jnp.where(lower, f_long_y + -r2y, f_long_y)
        share({4: w_x, 5: w_y, 6: r1x, 7: r1y, 8: r2x, 9: r2y})
        prox_x, prox_y = take(4, "next"), take(5, "next")
        prox_x = jnp.where(lower, prox_x, prox_x + take(6, "diag"))
        prox_y = jnp.where(lower, prox_y, prox_y + take(7, "diag"))
        # Distal share (node n, link prox(n) → n): transverse, minus the link
        # force, pressure (U_{k+1}: +r2 of compartment k via the partner;
        # L_{k+1}: −r1, local), drag.
        p2x = jnp.where(lower, -r1x, take(8, "partner"))
        p2y = jnp.where(lower, -r1y, take(9, "partner"))
        dist_x = trans_x - f_long_x + p2x + drag_x
        dist_y = trans_y - f_long_y + p2y + drag_y

        fx = jnp.where(has_next, prox_x, 0.0) + jnp.where(has_prev, dist_x, 0.0)
        fy = jnp.where(has_next, prox_y, 0.0) + jnp.where(has_prev, dist_y, 0.0)
        fx = fx + rep_x
        gravity = jnp.where(surface - y > 0, 0.0, -gravity_force)
        fy = fy + rep_y + gravity
        ax = jnp.where(free, fx * inv_masses, 0.0)
        ay = jnp.where(free, fy * inv_masses, 0.0)
        return ax, ay

    h = np.asarray(dt, dtype)
    half_h, sixth_h = np.asarray(0.5, dtype) * h, h / np.asarray(6.0, dtype)

    def deriv(state):
        x, y, vx, vy = state
        ax, ay = accelerations(x, y, vx, vy)
        return vx, vy, ax, ay

    def force_evaluation(i, carry):
        """Stage ``i % 4`` of RK4 substep ``i // 4``: one loop body for all
        100 evaluations (a quarter of the code of unrolled stages).

        Classical RK4 as in the reference: stage inputs s + a k with
        a = (0, h/2, h/2, h), the sum (((k1 + 2 k2) + 2 k3) + k4) accumulated
        in that order, s + h/6 · sum after the fourth stage.
        """
        s, k, acc = carry
        stage = lax.rem(i, 4)
        # Only selects of whole node vectors: Triton's lowering mistypes a
        # select between two scalar constants.
        inputs = tuple(
            jnp.where(
                stage == 0,
                si,
                jnp.where(stage == 3, si + h * ki, si + half_h * ki),
            )
            for si, ki in zip(s, k, strict=True)
        )
        k = deriv(inputs)
        doubled = (stage == 1) | (stage == 2)
        acc = tuple(
            jnp.where(stage == 0, ki, jnp.where(doubled, ai + 2.0 * ki, ai + ki))
            for ai, ki in zip(acc, k, strict=True)
        )
        s = tuple(
            jnp.where(stage == 3, si + sixth_h * ai, si)
            for si, ai in zip(s, acc, strict=True)
        )
        return s, k, acc

    x, y = load_state(pos_ref, 0), load_state(pos_ref, 1)
    # The base pair is fixed: its velocity is 0 whatever was passed in.
    vx = jnp.where(free, load_state(vel_ref, 0), 0.0)
    vy = jnp.where(free, load_state(vel_ref, 1), 0.0)
    state = (x, y, vx, vy)
    zeros = tuple(jnp.zeros_like(v) for v in state)
    (x, y, vx, vy), _, _ = lax.fori_loop(
        0, 4 * n_substeps, force_evaluation, (state, zeros, zeros)
    )
    for ref, c, value in (
        (pos_out_ref, 0, x),
        (pos_out_ref, 1, y),
        (vel_out_ref, 0, vx),
        (vel_out_ref, 1, vy),
    ):
        plgpu.store(ref.at[*block_nodes, jnp.int32(c)], value, mask=in_range)


def _pallas_step(
    table, positions, velocities, activations, *, static
) -> tuple[jax.Array, jax.Array]:
    """The kernel on ``[N, 22, 2]`` arms (``static``: the ``_Static`` settings)."""
    n_substeps, dt, block, num_warps, interpret = static
    n_arms = positions.shape[0]
    kernel = functools.partial(
        _kernel,
        n_arms=n_arms,
        block=block,
        n_substeps=n_substeps,
        dt=dt,
        interpret=interpret,
    )
    out = jax.ShapeDtypeStruct(positions.shape, positions.dtype)
    n_programs = pl.cdiv(n_arms, block)
    scratch_shape = (n_programs * block, _SCRATCH_ROWS, _NP)
    scratch = jax.ShapeDtypeStruct(scratch_shape, positions.dtype)
    pos, vel, _ = pl.pallas_call(
        kernel,
        out_shape=(out, out, scratch),
        grid=(n_programs,),
        interpret=interpret,
        compiler_params=plgpu.CompilerParams(num_warps=num_warps, num_stages=1),
        name="octopus_control_step",
    )(table, jnp.asarray(_TABLES), activations, positions, velocities)
    return pos, vel


@functools.cache
def _batched_step(static):
    """``_pallas_step`` with a ``vmap`` rule that folds new batch axes into N."""

    @jax.custom_batching.custom_vmap
    def step(table, positions, velocities, activations):
        return _pallas_step(table, positions, velocities, activations, static=static)

    @step.def_vmap
    def step_batched(axis_size, in_batched, table, positions, velocities, act):
        if in_batched[0]:
            raise ValueError(
                "octopus_step (physics='pallas'): the physical parameters must "
                "be the same for every arm; vmap over OctopusParams needs the "
                "XLA physics (physics='xla')"
            )

        def full(a, batched):
            a = a if batched else jnp.broadcast_to(a, (axis_size,) + a.shape)
            return a.reshape((-1,) + a.shape[2:])

        pos, vel, act = (
            full(a, b)
            for a, b in zip((positions, velocities, act), in_batched[1:], strict=True)
        )
        pos, vel = step(table, pos, vel, act)
        shape = (axis_size, -1) + pos.shape[1:]
        return (pos.reshape(shape), vel.reshape(shape)), (True, True)

    return step


@functools.partial(jax.jit, static_argnames=("block_arms", "num_warps", "interpret"))
def octopus_step(
    params: OctopusParams,
    positions: jax.typing.ArrayLike,
    velocities: jax.typing.ArrayLike,
    activations: jax.typing.ArrayLike,
    *,
    block_arms: int = 1,
    num_warps: int = 4,
    interpret: bool | None = None,
) -> tuple[jax.Array, jax.Array]:
    """:func:`~acerjax.envs.octopus.physics_step` as one Pallas kernel.

    Same arguments, result and dtype rule as the reference (25 RK4 substeps
    of h = 0.2, activations clamped to [0, 1], base pair fixed); ``vmap`` it
    for batches: all arms of the batch run in one launch. The physical
    parameters must be shared by the batch; the kernel has no derivative rule
    (differentiate the XLA physics).

    Args:
      params: physical constants (``OctopusArm().default_params``).
      positions: ``[22, 2]`` node positions, order U0…U10, L0…L10.
      velocities: ``[22, 2]`` node velocities (base rows are treated as 0).
      activations: ``[30]``, [dorsal, transverse, ventral] per compartment.
      block_arms: arms per program (a power of two).
      num_warps: warps per program (Triton).
      interpret: run the kernel in Pallas interpret mode; default: off a GPU.

    Returns:
      ``(positions, velocities)`` after the step, ``[22, 2]`` each.

    Example:
      >>> import numpy as np
      >>> from acerjax.envs.octopus import OctopusArm, constants
      >>> from acerjax.kernels.octopus_step import octopus_step
      >>> params = OctopusArm().default_params.replace(n_substeps=2)
      >>> pos, vel = octopus_step(params, constants.INITIAL_POSITIONS,
      ...                         np.zeros((22, 2)), np.ones(30))
      >>> pos.shape, bool(abs(pos[10, 0] - 10.0) < 0.1)
      ((22, 2), True)

    References:
      ``docs/octopus_arm.md`` §3–§4 (the ICML'06 octopus simulator).
    """
    positions, velocities = jnp.asarray(positions), jnp.asarray(velocities)
    if positions.shape != (_N, 2):
        raise ValueError(
            f"positions must be [22, 2] (vmap for batches), got {positions.shape}"
        )
    if block_arms < 1 or block_arms & (block_arms - 1):
        raise ValueError(f"block_arms must be a power of two, got {block_arms}")
    validate_params(params)
    dtype = _compute_dtype(positions, velocities)
    if interpret is None:
        interpret = jax.default_backend() != "gpu"
    static = (
        params.n_substeps,
        float(params.dt),
        block_arms,
        num_warps,
        interpret,
    )
    step = _batched_step(static)
    pos, vel = step(
        coefficient_table(params, dtype),
        positions.astype(dtype)[None],
        velocities.astype(dtype)[None],
        jnp.asarray(activations, dtype)[None],
    )
    return pos[0], vel[0]
