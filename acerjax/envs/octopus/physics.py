"""Octopus-arm dynamics: forces, RK4, one control step (docs/octopus_arm.md §2–§4).

The arm is handled as per-coordinate ``[2, 11, *batch]`` arrays (row 0 the
upper / dorsal nodes U0…U10, row 1 the lower / ventral nodes L0…L10, batch
last). With that layout every force of the model is a static slice of the arm:

* longitudinal muscles and water-drag axes: ``x[:, 1:] − x[:, :-1]`` (both rows
  at once: dorsal and ventral),
* transverse muscles: ``x[1, 1:] − x[0, 1:]``,
* compartment k: vertices ``U_k, U_{k+1}, L_{k+1}, L_k``,

and forces on the proximal / distal node of each link are added back with a
one-element pad. Only repulsion is all-pairs (231 unordered pairs through a
static gather). XLA fuses this into a handful of loops per force evaluation.

Batching: ``physics_step`` has a ``custom_vmap`` rule that puts the ``vmap``
axis last (``[2, 11, B]``), so batched arithmetic runs over contiguous batch
elements; the default rule would put it first (``[B, 2, 11]``) and loop over
rows of 10–11 elements (2.7× slower per environment on CPU).

All arithmetic runs in the dtype of the positions/velocities passed in;
parameters and NumPy constants are cast to it.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from acerjax.envs.octopus import constants
from acerjax.envs.octopus.structs import OctopusParams, validate_params


class _Physical(NamedTuple):
    """The physical parameters in the compute dtype, shape ``batch`` (() or [B])."""

    friction_tangential: jax.Array
    friction_perpendicular: jax.Array
    pressure: jax.Array
    gravity: jax.Array
    surface_level: jax.Array
    muscle_active: jax.Array
    muscle_passive: jax.Array
    muscle_min_length: jax.Array
    muscle_damping: jax.Array
    repulsion_constant: jax.Array
    repulsion_power: jax.Array
    repulsion_threshold: jax.Array


def _physical(params: OctopusParams, dtype) -> _Physical:
    return _Physical(
        *(jnp.asarray(getattr(params, f), dtype) for f in _Physical._fields)
    )


class _Coefficients(NamedTuple):
    """Per-step constants (derived from params inside the step, never stored).

    Array shapes are given for one arm; with trailing batch dims they gain
    singleton (constants) or batch (parameter-derived) trailing axes.
    """

    ka_long: jax.Array  # [2, 10] κ_A of dorsal (row 0) / ventral (row 1) muscles
    kp_long: jax.Array
    kd_long: jax.Array
    ka_trans: jax.Array  # [10] κ_A of transverse muscles
    kp_trans: jax.Array
    kd_trans: jax.Array
    rest_long: jax.Array  # [2, 10]
    rest_trans: jax.Array  # [10]
    min_length: jax.Array  # λ_min
    area0: jax.Array  # [10] |A0|
    pressure: jax.Array
    mu_t: jax.Array
    mu_perp: jax.Array
    gravity_force: jax.Array  # [2, 11] g·m
    surface: jax.Array
    rep_c: jax.Array
    rep_p: jax.Array
    rep_d: jax.Array
    inv_masses: jax.Array  # [2, 11] 1/m (base column 1, unused)
    free: jax.Array  # [2, 11] bool, False at the base


def _coefficients(phys: _Physical, batch_ndim: int = 0) -> _Coefficients:
    """Muscle coefficients etc. from the physical parameters (docs/octopus_arm.md §3.1).

    Longitudinal κ = ½ μ w² / L0, transverse κ = μ L0, evaluated left to right as
    in the reference code. ``batch_ndim`` trailing batch axes are appended to the
    geometry constants so they broadcast against ``[..., *batch]`` arrays.
    """
    dtype = phys.pressure.dtype

    def c(array, dt=dtype):
        a = jnp.asarray(array, dt)
        return a.reshape(a.shape + (1,) * batch_ndim)

    w, rest_long = c(constants.WIDTH_LONGITUDINAL), c(constants.REST_LONGITUDINAL)
    rest_trans = c(constants.REST_TRANSVERSE)

    def long(mu):
        return 0.5 * mu * w * w / rest_long

    masses = c(constants.NODE_MASSES_2D)
    return _Coefficients(
        ka_long=long(phys.muscle_active),
        kp_long=long(phys.muscle_passive),
        kd_long=long(phys.muscle_damping),
        ka_trans=phys.muscle_active * rest_trans,
        kp_trans=phys.muscle_passive * rest_trans,
        kd_trans=phys.muscle_damping * rest_trans,
        rest_long=rest_long,
        rest_trans=rest_trans,
        min_length=phys.muscle_min_length,
        area0=jnp.abs(c(constants.INITIAL_AREAS)),
        pressure=phys.pressure,
        mu_t=phys.friction_tangential,
        mu_perp=phys.friction_perpendicular,
        gravity_force=phys.gravity * masses,
        surface=phys.surface_level,
        rep_c=phys.repulsion_constant,
        rep_p=phys.repulsion_power,
        rep_d=phys.repulsion_threshold,
        inv_masses=1.0 / masses,
        free=c(constants.FREE_MASK, bool),
    )


# Unordered node pairs as shifts: row s − 1 pairs node i with (i + s) mod 22,
# s = 1…11. Rows 1…10 hold every pair once; row 11 holds each pair (i, i + 11)
# twice, once from either side, so it needs no reaction term.
_SHIFTS = np.arange(1, constants.N_NODES // 2 + 1)[:, None]
_NODES = np.arange(constants.N_NODES)[None, :]
_PAIR_PARTNER = ((_NODES + _SHIFTS) % constants.N_NODES).astype(np.int32)  # [11, 22]
# Flat index into rows 1…10 of the [11, 22] pair forces: the force that node j
# exerts, as partner, on node (j − s) mod 22.
_PAIR_REACTION = (
    (_SHIFTS[:-1] - 1) * constants.N_NODES + (_NODES - _SHIFTS[:-1]) % constants.N_NODES
).astype(np.int32)  # [10, 22] (int32: indices must not change with x64)


def _safe_unit(ex: jax.Array, ey: jax.Array):
    """``(|e|, e/|e|)`` with ``unit(0) = 0`` (docs/octopus_arm.md notation)."""
    length = jnp.sqrt(ex * ex + ey * ey)
    nonzero = length > 0
    inv = jnp.where(nonzero, 1.0 / jnp.where(nonzero, length, 1.0), 0.0)
    return length, ex * inv, ey * inv


def _muscle_tension(coef, length, nx, ny, dvx, dvy, alpha, rest, ka, kp, kd):
    """Contractile tension T of linear damped muscles (docs/octopus_arm.md §3.1).

    ``T = (κ_A α + κ_P)(λ − λ_min)⁺ + κ_D (v_a − v_b)·n`` for a muscle whose
    unit vector ``n`` points from node a to node b (``(dvx, dvy) = v_a − v_b``);
    the force on a is ``+T n``, on b ``−T n`` (T > 0 contracts).
    """
    lam = length / rest
    elastic = jnp.where(
        lam > coef.min_length, (ka * alpha + kp) * (lam - coef.min_length), 0.0
    )
    return elastic + (dvx * nx + dvy * ny) * kd


def _pad_prox(a: jax.Array) -> jax.Array:
    """[2, 10, *b] per-link values → [2, 11, *b] on the proximal node (index k)."""
    return jnp.pad(a, [(0, 0), (0, 1)] + [(0, 0)] * (a.ndim - 2))


def _pad_dist(a: jax.Array) -> jax.Array:
    """[2, 10, *b] per-link values → [2, 11, *b] on the distal node (index k + 1)."""
    return jnp.pad(a, [(0, 0), (1, 0)] + [(0, 0)] * (a.ndim - 2))


def _accelerations(coef: _Coefficients, x, y, vx, vy, act_long, act_trans):
    """Net force / mass on every node, ``[2, 11, *batch]`` per coordinate.

    Which forces act on which node: docs/octopus_arm.md §2.4.

    Args:
      coef: per-step constants.
      x, y, vx, vy: ``[2, 11, *batch]`` positions and velocities (row 0 upper,
        row 1 lower; any trailing batch dims).
      act_long: ``[2, 10, *batch]`` dorsal (row 0) and ventral (row 1) activations.
      act_trans: ``[10, *batch]`` transverse activations.
    """
    # Longitudinal links U_k→U_{k+1}, L_k→L_{k+1}: muscles and drag axes.
    lx, ly = x[:, 1:] - x[:, :-1], y[:, 1:] - y[:, :-1]
    l_len, l_nx, l_ny = _safe_unit(lx, ly)
    t_long = _muscle_tension(
        coef,
        l_len,
        l_nx,
        l_ny,
        vx[:, :-1] - vx[:, 1:],
        vy[:, :-1] - vy[:, 1:],
        act_long,
        coef.rest_long,
        coef.ka_long,
        coef.kp_long,
        coef.kd_long,
    )
    f_long_x, f_long_y = t_long * l_nx, t_long * l_ny  # on the proximal node

    # Transverse links U_{k+1}→L_{k+1}.
    tx, ty = x[1, 1:] - x[0, 1:], y[1, 1:] - y[0, 1:]
    t_len, t_nx, t_ny = _safe_unit(tx, ty)
    t_trans = _muscle_tension(
        coef,
        t_len,
        t_nx,
        t_ny,
        vx[0, 1:] - vx[1, 1:],
        vy[0, 1:] - vy[1, 1:],
        act_trans,
        coef.rest_trans,
        coef.ka_trans,
        coef.kp_trans,
        coef.kd_trans,
    )
    f_tr_x, f_tr_y = t_trans * t_nx, t_trans * t_ny  # on U_{k+1}; −f on L_{k+1}

    # Pressure (docs/octopus_arm.md §3.2): vertices d = U_k, dt = U_{k+1},
    # tv = L_{k+1}, v = L_k; A = ½ (tv − d) × (dt − v),
    # p = sgn(A) sgn(q) √|q| with q = P(|A| − |A0|);
    # vertex j gets p R270(x_{j+} − x_{j−}), R270(a, b) = (b, −a).
    d2x, d2y = x[1, 1:] - x[0, :-1], y[1, 1:] - y[0, :-1]  # tv − d
    d1x, d1y = x[0, 1:] - x[1, :-1], y[0, 1:] - y[1, :-1]  # dt − v
    area = 0.5 * (d2x * d1y - d2y * d1x)
    q = coef.pressure * (jnp.abs(area) - coef.area0)
    p = jnp.sign(area) * jnp.sign(q) * jnp.sqrt(jnp.abs(q))
    r1x, r1y = p * d1y, -p * d1x  # p R270(dt − v): + on d, − on tv
    r2x, r2y = p * d2y, -p * d2x  # p R270(tv − d): + on dt, − on v

    # Axial water drag on U_{k+1}, L_{k+1} (docs/octopus_arm.md §3.3),
    # axis = unit(x_n − x_prox):
    # F = −μ_t |v_t| v_t â − μ_⊥ |v_⊥| v_⊥.
    nvx, nvy = vx[:, 1:], vy[:, 1:]
    v_tan = nvx * l_nx + nvy * l_ny
    per_x, per_y = nvx - v_tan * l_nx, nvy - v_tan * l_ny
    v_per = jnp.sqrt(per_x * per_x + per_y * per_y)
    drag_tan = -coef.mu_t * jnp.abs(v_tan) * v_tan
    drag_x = drag_tan * l_nx - coef.mu_perp * v_per * per_x
    drag_y = drag_tan * l_ny - coef.mu_perp * v_per * per_y

    # Repulsion from every other node closer than d_r (docs/octopus_arm.md §3.5):
    # F_i += c_r / d^p_r · unit(x_i − x_j). Each unordered pair is evaluated once
    # (the pair (i, i + s mod 22) for s = 1…11, see _PAIR_PARTNER) and its
    # reaction added to the partner, which halves the transcendental work.
    batch = x.shape[2:]
    px, py = (
        x.reshape((constants.N_NODES,) + batch),
        y.reshape((constants.N_NODES,) + batch),
    )
    rx, ry = px[None] - px[_PAIR_PARTNER], py[None] - py[_PAIR_PARTNER]
    d2 = rx * rx + ry * ry
    close = (d2 < coef.rep_d * coef.rep_d) & (d2 > 0)
    # c / d^p / d = c · exp(−(p + 1)/2 · log d²)
    log_d2 = jnp.log(jnp.where(close, d2, 1.0))
    mag = jnp.where(
        close, coef.rep_c * jnp.exp(-0.5 * (coef.rep_p + 1.0) * log_d2), 0.0
    )
    wx, wy = mag * rx, mag * ry  # [11, 22, *batch] force on i from partner i + s
    flat = (-1,) + batch
    rep_x = jnp.sum(wx, 0) - jnp.sum(wx[:-1].reshape(flat)[_PAIR_REACTION], 0)
    rep_y = jnp.sum(wy, 0) - jnp.sum(wy[:-1].reshape(flat)[_PAIR_REACTION], 0)
    rep_x, rep_y = rep_x.reshape(x.shape), rep_y.reshape(x.shape)

    # Sum per node: links give a proximal and a distal share.
    trans_x, trans_y = jnp.stack([f_tr_x, -f_tr_x]), jnp.stack([f_tr_y, -f_tr_y])
    prox_x, prox_y = (
        f_long_x + jnp.stack([r1x, -r2x]),
        f_long_y + jnp.stack([r1y, -r2y]),
    )
    dist_x = trans_x - f_long_x + jnp.stack([r2x, -r1x]) + drag_x
    dist_y = trans_y - f_long_y + jnp.stack([r2y, -r1y]) + drag_y
    fx = _pad_prox(prox_x) + _pad_dist(dist_x) + rep_x
    # Gravity −g m always, buoyancy +g m below the surface (docs/octopus_arm.md §3.4).
    gravity = jnp.where(coef.surface - y > 0, 0.0, -coef.gravity_force)
    fy = _pad_prox(prox_y) + _pad_dist(dist_y) + rep_y + gravity

    # a = F · (1/m); the base pair is fixed (mass 1e100, docs/octopus_arm.md §2.5).
    ax = jnp.where(coef.free, fx * coef.inv_masses, 0.0)
    ay = jnp.where(coef.free, fy * coef.inv_masses, 0.0)
    return ax, ay


def _split(a: jax.Array) -> tuple[jax.Array, jax.Array]:
    """``[*b, 22, 2]`` node array → per-coordinate ``[2, 11, *b]`` arrays."""
    nb = a.ndim - 2
    a = a.reshape(a.shape[:nb] + (2, constants.N_PAIRS, 2))
    x, y = a[..., 0], a[..., 1]
    return jnp.moveaxis(x, range(nb), range(-nb, 0)), jnp.moveaxis(
        y, range(nb), range(-nb, 0)
    )


def _merge(x: jax.Array, y: jax.Array) -> jax.Array:
    """Inverse of :func:`_split`."""
    nb = x.ndim - 2
    a = jnp.stack([x, y], axis=-1 if nb == 0 else 2)  # [2, 11, 2, *b]
    a = jnp.moveaxis(a, range(3, 3 + nb), range(nb))
    return a.reshape(a.shape[:nb] + (constants.N_NODES, 2))


def _integrate(
    phys: _Physical, positions, velocities, activations, *, n_substeps, dt, unroll
):
    """``n_substeps`` RK4 steps; arrays with 0 or more leading batch dims."""
    nb = positions.ndim - 2
    coef = _coefficients(phys, nb)
    act = jnp.moveaxis(activations, range(nb), range(-nb, 0))  # [30, *b]
    act = act.reshape((constants.N_COMPARTMENTS, 3) + act.shape[1:])
    act_long, act_trans = jnp.stack([act[:, 0], act[:, 2]]), act[:, 1]
    h = jnp.asarray(dt, positions.dtype)

    def deriv(state):
        x, y, vx, vy = state
        ax, ay = _accelerations(coef, x, y, vx, vy, act_long, act_trans)
        return vx, vy, ax, ay

    def axpy(a, k, s):
        return tuple(si + a * ki for si, ki in zip(s, k, strict=True))

    def rk4_substep(_, s):
        # Classical RK4, summed as (((k1 + 2 k2) + 2 k3) + k4) like the original.
        k1 = deriv(s)
        k2 = deriv(axpy(0.5 * h, k1, s))
        k3 = deriv(axpy(0.5 * h, k2, s))
        k4 = deriv(axpy(h, k3, s))
        return tuple(
            si + h / 6.0 * (a + 2.0 * b + 2.0 * c + d)
            for si, a, b, c, d in zip(s, k1, k2, k3, k4, strict=True)
        )

    x, y = _split(positions)
    vx, vy = _split(velocities)
    # The base pair is fixed: its velocity is 0 whatever was passed in.
    state = (x, y, jnp.where(coef.free, vx, 0.0), jnp.where(coef.free, vy, 0.0))
    x, y, vx, vy = lax.fori_loop(0, n_substeps, rk4_substep, state, unroll=unroll)
    return _merge(x, y), _merge(vx, vy)


@functools.cache
def _integrator(n_substeps: int, dt: float, unroll: int):
    """``_integrate`` for static settings, with the batch-last ``vmap`` rule.

    Forward values (also under ``vmap``) come from the custom rule; derivatives
    (``jvp``/``grad``) from differentiating the plain integrator.
    """
    run = functools.partial(_integrate, n_substeps=n_substeps, dt=dt, unroll=unroll)

    @jax.custom_batching.custom_vmap
    def integrate(phys, positions, velocities, activations):
        return run(phys, positions, velocities, activations)

    @integrate.def_vmap
    def integrate_batched(axis_size, in_batched, phys, pos, vel, act):
        def full(a, batched):
            return a if batched else jnp.broadcast_to(a, (axis_size,) + jnp.shape(a))

        phys_b, pos_b, vel_b, act_b = in_batched
        phys = jax.tree.map(full, phys, phys_b)
        out = run(phys, full(pos, pos_b), full(vel, vel_b), full(act, act_b))
        return out, (True, True)

    # custom_vmap has no reverse-mode rule; differentiate the plain code instead.
    @jax.custom_jvp
    def integrate_differentiable(phys, positions, velocities, activations):
        return integrate(phys, positions, velocities, activations)

    @integrate_differentiable.defjvp
    def integrate_jvp(primals, tangents):
        return jax.jvp(run, primals, tangents)

    return integrate_differentiable


def _compute_dtype(*arrays) -> jnp.dtype:
    dtype = jnp.result_type(*arrays)
    return dtype if jnp.issubdtype(dtype, jnp.floating) else jnp.result_type(float)


@jax.jit
def physics_step(
    params: OctopusParams,
    positions: jax.typing.ArrayLike,
    velocities: jax.typing.ArrayLike,
    activations: jax.typing.ArrayLike,
) -> tuple[jax.Array, jax.Array]:
    """One control step: 25 RK4 substeps of h = 0.2 with activations held.

    ẋ = v, v̇ = F(x, v; α)/m with muscle, pressure (square-root law), quadratic
    anisotropic drag, gravity/buoyancy and repulsion forces
    (docs/octopus_arm.md §3); the base pair is fixed. Runs in the dtype of
    ``positions``/``velocities`` (float64 if the caller enabled x64 and passes
    float64, float32 otherwise). ``vmap`` it
    for batches (its batching rule keeps the batch axis contiguous).

    Args:
      params: physical constants (``OctopusArm().default_params``).
      positions: ``[22, 2]`` node positions, order U0…U10, L0…L10.
      velocities: ``[22, 2]`` node velocities (base rows are treated as 0).
      activations: ``[30]``, [dorsal, transverse, ventral] per compartment from
        base to tip; clamped to [0, 1] as in the ICML'06 simulator.

    Returns:
      ``(positions, velocities)`` after the step, ``[22, 2]`` each.

    Example:
      >>> import numpy as np
      >>> from acerjax.envs.octopus import OctopusArm, physics_step, constants
      >>> params = OctopusArm().default_params
      >>> pos, vel = physics_step(params, constants.INITIAL_POSITIONS,
      ...                         np.zeros((22, 2)), np.zeros(30))
      >>> pos.shape, bool(abs(pos[10, 0] - 10.0) < 0.1)
      ((22, 2), True)

    References:
      ``docs/octopus_arm.md`` §3–§4 (the ICML'06 octopus simulator).
    """
    positions, velocities = jnp.asarray(positions), jnp.asarray(velocities)
    if positions.shape != (constants.N_NODES, 2):
        raise ValueError(
            f"positions must be [22, 2] (vmap for batches), got {positions.shape}"
        )
    dtype = _compute_dtype(positions, velocities)
    activations = jnp.clip(jnp.asarray(activations, dtype), 0.0, 1.0)
    validate_params(params)
    unroll = params.substep_unroll
    if unroll is None:
        unroll = 1 if jax.default_backend() == "cpu" else 5
    integrate = _integrator(params.n_substeps, float(params.dt), unroll)
    return integrate(
        _physical(params, dtype),
        positions.astype(dtype),
        velocities.astype(dtype),
        activations,
    )


def compartment_areas(positions: jax.typing.ArrayLike) -> jax.Array:
    """Signed areas ``[10]`` (positive = default clockwise orientation).

    docs/octopus_arm.md §3.2.
    """
    x, y = _split(jnp.asarray(positions))
    d2x, d2y = x[1, 1:] - x[0, :-1], y[1, 1:] - y[0, :-1]
    d1x, d1y = x[0, 1:] - x[1, :-1], y[0, 1:] - y[1, :-1]
    return 0.5 * (d2x * d1y - d2y * d1x)
