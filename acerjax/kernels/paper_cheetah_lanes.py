"""The half-cheetah's per-joint arithmetic on lane vectors, inside a Pallas program.

The fused control step (:mod:`acerjax.kernels.paper_cheetah_step`) keeps the
walker of one environment in registers as ``[16]`` lane vectors: lane ``j``
holds joint ``j`` (or link ``j``), lanes 10…15 are padding, exact zeros in
the state, masked out of every result and reduction. x and y are separate
vectors (Triton cannot split a loaded ``[16, 2]``). This module holds the
XLA port's geometry, control law and chain solve rewritten for that layout,
term by term in the port's operand order; the elementwise functions of the
port (:func:`~acerjax.envs.paper_cheetah.geometry.angle_to_xy`,
``standardized_arc``, ``time_after_impact``, ``_step_forward`` and the
chain's ``CalculateBackwards`` variants, ``chain.VARIANTS``) are called as
they are.

Neighbour access without slicing (Triton lowers no slices of loaded values):
:class:`Lanes` stores vectors to this program's rows of a scratch buffer
(L1/L2 resident), passes a block barrier and loads them back at shifted
indices. The chain solve's two recursions run as loops over joints on
scalars loaded from and stored to the same scratch; the backward pass runs
only the variant the C# dispatch picks (``chain.variant_index``, a
``lax.switch``), where the port evaluates all seven and selects.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jax.experimental.pallas import triton as plgpu

from acerjax.envs.paper_cheetah import chain, events, geometry, model

LANES = 16  # joints padded to a power of two (Triton block sizes)
N = model.N_JOINTS
_CT = model.COMPENSATION_TIME


def i32(value) -> jax.Array:
    """An int32 scalar (indices into refs must all be int32, x64 or not)."""
    return jnp.asarray(value, jnp.int32)


# ------------------------------------------------------------- constant table

_TABLE_ROWS = (
    "mass",  # MASSES per joint
    "ll",  # nominal length of link k (1 on padding: a safe divisor)
    "ll_prev",  # ll[j - 1] at joint j (1 at joint 0 and padding)
    "lo",  # MIN_ARCS (NaN at the paws, as in the port)
    "hi",  # MAX_ARCS
    "lo0",  # MIN_ARCS, NaN → 0 (the constraint targets)
    "hi0",  # MAX_ARCS, NaN → 0
    "always",  # 1 for the always-stiff joints 4 and 5
    "always_arc_w",  # ALWAYS_STIFF_ARC_W, NaN → 0
    "nominal_prev",  # NOMINAL_ARCS[j - 1] at joint j (1..8)
    "actuated",  # 1 at the joints p = 1, 2, 3, 6, 7, 8
    "substep_dt",  # SUBSTEP_DTS at lane s
)
TX = {name: i for i, name in enumerate(_TABLE_ROWS)}


def constant_table() -> np.ndarray:
    """The model's constants laid out per lane, ``[12, 16]`` float64."""
    t = np.zeros((len(_TABLE_ROWS), LANES))
    t[TX["mass"], :N] = model.MASSES
    t[TX["ll"]] = 1.0
    t[TX["ll"], : N - 1] = model.LINK_LENGTHS
    t[TX["ll_prev"]] = 1.0
    t[TX["ll_prev"], 1:N] = model.LINK_LENGTHS
    t[TX["lo"], :N] = model.MIN_ARCS
    t[TX["hi"], :N] = model.MAX_ARCS
    t[TX["lo0"], :N] = np.nan_to_num(model.MIN_ARCS)
    t[TX["hi0"], :N] = np.nan_to_num(model.MAX_ARCS)
    t[TX["always"], :N] = model.ALWAYS_STIFF
    t[TX["always_arc_w"], :N] = np.nan_to_num(model.ALWAYS_STIFF_ARC_W)
    t[TX["nominal_prev"], 1 : N - 1] = model.NOMINAL_ARCS
    t[TX["actuated"], model.ACTUATED] = 1.0
    t[TX["substep_dt"], : model.SUBSTEP_DTS.shape[0]] = model.SUBSTEP_DTS
    return t


# ------------------------------------------------------------- scratch rows

SHIFT_ROWS = 8  # vectors shifted at once, at most
_CHAIN_INPUTS = (
    "aw_x",
    "aw_y",
    "fe_x",
    "fe_y",
    "r_x",
    "r_y",
    "l_x",
    "l_y",
    "e",
    "proper",
    "led",
    "active",
)
# Backward coefficients the forward pass reads (chain._Backward fields).
_COEFS = (("A", 4), ("b", 2), ("C", 4), ("d", 2), ("Bw", 2), ("Dw", 2), ("G", 2))
_COEF_SCALARS = ("Hw", "H")
_FORWARD = ("acc_x", "acc_y", "tau_w", "fd_x", "fd_y")


def _rows() -> dict[str, int]:
    names = [f"shift{k}" for k in range(SHIFT_ROWS)]
    names += list(_CHAIN_INPUTS)
    names += [f"{f}{k}" for f, n in _COEFS for k in range(n)] + list(_COEF_SCALARS)
    names += list(_FORWARD)
    return {name: i for i, name in enumerate(names)}


SX = _rows()
SCRATCH_ROWS = len(SX)


class Lanes:
    """One program's lane helpers: masks, picks, shifts through the scratch.

    Args:
      scratch_ref: ``[programs, SCRATCH_ROWS, 16]`` float64 scratch output.
      table_ref: ``[12, 16]`` :func:`constant_table`.
      program: this program's row of the scratch.
      interpret: Pallas interpret mode (runs a program sequentially: no
        barriers).
    """

    def __init__(self, scratch_ref, table_ref, program, interpret: bool):
        self.scratch = scratch_ref
        self.table_ref = table_ref
        self.program = program
        self.interpret = interpret
        self.lane = lax.broadcasted_iota(jnp.int32, (LANES,), 0)
        self.real = self.lane < N
        self.link = self.lane < N - 1
        self.inner = (self.lane >= 1) & (self.lane <= N - 2)
        self.table = {
            name: plgpu.load(table_ref.at[i32(i), self.lane]) for name, i in TX.items()
        }
        self.always = self.table["always"] > 0.5
        self.actuated = self.table["actuated"] > 0.5

    def barrier(self):
        if not self.interpret:  # interpret mode runs the program sequentially
            plgpu.debug_barrier()

    def ref(self, row: str, index):
        return self.scratch.at[self.program, i32(SX[row]), index]

    def put(self, row: str, value):
        """Stores a ``[16]`` vector to a scratch row (read after a barrier)."""
        plgpu.store(self.ref(row, self.lane), value)

    def row(self, row: str):
        """A scratch row as a ``[16]`` vector, 0 on padding."""
        return plgpu.load(self.ref(row, self.lane), mask=self.real, other=0.0)

    def row_next(self, row: str):
        """A scratch row shifted by one: ``v[j + 1]`` at lane j, 0 from lane 9."""
        index = jnp.minimum(self.lane + 1, N - 1)
        return plgpu.load(self.ref(row, index), mask=self.lane + 1 < N, other=0.0)

    def at(self, row: str, index):
        """One scalar of a scratch row."""
        return plgpu.load(self.ref(row, index))

    def set_at(self, row: str, index, value):
        plgpu.store(self.ref(row, index), value)

    def shift(self, vectors, by: int):
        """``v[j + by]`` at lane j, 0 where ``j + by`` is no joint, per vector.

        Barriers before the stores (earlier reads of the rows are done) and
        after them (the stores are visible).
        """
        assert len(vectors) <= SHIFT_ROWS
        self.barrier()
        for k, v in enumerate(vectors):
            self.put(f"shift{k}", v)
        self.barrier()
        source = self.lane + by
        ok = (source >= 0) & (source < N)
        index = jnp.clip(source, 0, N - 1)
        return [
            plgpu.load(self.ref(f"shift{k}", index), mask=ok, other=0.0)
            for k in range(len(vectors))
        ]

    def pick(self, v, index):
        """``v[index]`` (exact, signed zeros and NaN included), a scalar."""
        lane = lax.broadcasted_iota(jnp.int32, v.shape, 0)
        return jnp.max(jnp.where(lane == index, v, -jnp.inf))

    def pick_int(self, v, index):
        """``v[index]`` of an int32 vector (a max: a sum would widen to int64)."""
        lane = lax.broadcasted_iota(jnp.int32, v.shape, 0)
        return jnp.max(jnp.where(lane == index, v, jnp.iinfo(jnp.int32).min))


# ------------------------------------------------------------- geometry


class Links(NamedTuple):
    """The links of one pose, lane k = link k (k < 9, 0 on padding)."""

    dx: tuple  # x[k+1] - x[k]
    r: tuple  # unit direction
    big_l: tuple  # TurnedLeft(rl) / |rl|²


def links(ln: Lanes, px, py, extra=(), ahead=()):
    """:func:`geometry.links`, in one shift with other vectors.

    Returns ``(Links, [v[k+1] - v[k] for v in extra], [v[j+1] for v in
    ahead])``.
    """
    own = [px, py, *extra]
    shifted = ln.shift([*own, *ahead], +1)
    diffs = [
        jnp.where(ln.link, n - v, 0.0)
        for n, v in zip(shifted[: len(own)], own, strict=True)
    ]
    rlx, rly = diffs[0], diffs[1]
    lsq = jnp.where(ln.link, rlx * rlx + rly * rly, 1.0)
    length = jnp.sqrt(lsq)
    r = (rlx / length, rly / length)
    big_l = (-rly / lsq, rlx / lsq)
    return Links((rlx, rly), r, big_l), diffs[2:], shifted[len(own) :]


def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1]


def _arcs(ln: Lanes, r, r_prev):
    # geometry.joint_arcs: r_{j-1}.AngleTo(r_j), 0 at the paws.
    arcs = geometry.angle_to_xy(r_prev[0], r_prev[1], r[0], r[1])
    return jnp.where(ln.inner, arcs, 0.0)


def _per_link(ln: Lanes, big_l, dx):
    # geometry._arc_rates' (x_{k+1} - x_k)·L_k.
    return jnp.where(ln.link, _dot(dx, big_l), 0.0)


def _rates(ln: Lanes, per_link, per_link_prev):
    return jnp.where(ln.inner, per_link - per_link_prev, 0.0)


def arc_rates(ln: Lanes, big_l, dx):
    """``geometry._arc_rates`` from the links' normals and ``x[k+1] - x[k]``."""
    per_link = _per_link(ln, big_l, dx)
    (prev,) = ln.shift([per_link], -1)
    return _rates(ln, per_link, prev)


def arc_rates_of(ln: Lanes, big_l, x, y):
    """Arc rates of the joint vectors ``(x, y)`` (velocities or accelerations)."""
    nx, ny = ln.shift([x, y], +1)
    dx = (jnp.where(ln.link, nx - x, 0.0), jnp.where(ln.link, ny - y, 0.0))
    return arc_rates(ln, big_l, dx)


# ------------------------------------------------------------- control law


def torques(ln: Lanes, px, py, vx, vy, action, max_taus, kp, kd):
    """:func:`acerjax.envs.paper_cheetah.control.torques` on lanes.

    ``action`` and ``max_taus`` are ``[16]`` with entry i at lane p[i].
    Returns ``(taus [16], excess [16])``, both 0 off the actuated joints.
    """
    lk, (dvx, dvy), _ = links(ln, px, py, (vx, vy))
    one, zero = jnp.ones_like(px), jnp.zeros_like(px)
    arcs = jnp.where(ln.link, geometry.angle_to_xy(one, zero, *lk.r), 0.0)
    rx, ry = lk.r
    d_arcs = jnp.where(ln.link, (-ry * dvx + rx * dvy) / ln.table["ll"], 0.0)
    arcs_prev, d_arcs_prev = ln.shift([arcs, d_arcs], -1)
    arc = geometry.standardized_arc((arcs - arcs_prev) - ln.table["nominal_prev"])
    d_arc = d_arcs - d_arcs_prev
    pd = jnp.arctan(-arc * kp - d_arc * kd) * 2 / model.PI
    u = pd + action
    clipped = jnp.clip(u, -1.0, 1.0)
    taus = jnp.where(ln.actuated, clipped * max_taus, 0.0)
    excess = jnp.where(ln.actuated, jnp.abs(clipped - u), 0.0)
    return taus, excess


# ------------------------------------------------------------- chain solve


class Constraints(NamedTuple):
    """:class:`chain.Constraints` on lanes (bool vectors; lead_acc as x, y)."""

    led: jax.Array
    lead_acc: tuple
    stiff: jax.Array
    arc_w: jax.Array
    const_acc: jax.Array
    alpha_w: jax.Array


class Solution(NamedTuple):
    """One solve on lanes, with the geometry the trip reuses."""

    acc: tuple  # joint accelerations (velocity jumps under impact)
    acc_next: tuple  # acc[j + 1] at lane j (0 at 9)
    tau_w: jax.Array
    fi_y: jax.Array  # events._fi_y: the vertical force the ground holds
    links: Links
    dv: tuple  # vel[k+1] - vel[k]
    arcs: jax.Array  # joint arcs of the pose
    arc_v: jax.Array  # joint arc velocities


def _external_forces(ln: Lanes, r, r_prev, taus, taus_prev, taus_next):
    """:func:`chain.external_forces`: gravity, then the torques of joints 0..9.

    ``r_prev``, ``taus_prev``, ``taus_next``: ``r[j-1]``, ``taus[j∓1]`` at lane j.
    """
    rpx, rpy = r_prev
    ll, ll_prev = ln.table["ll"], ln.table["ll_prev"]
    has_prev = ln.real & (ln.lane >= 1)
    has_next = ln.link

    def term(mask, v, s):
        return tuple(jnp.where(mask, c * s, 0.0) for c in v)

    from_prev = term(has_prev, (-rpy, rpx), taus_prev / ll_prev)
    own_prev = term(has_prev, (rpy, -rpx), taus / ll_prev)
    own_next = term(has_next, (r[1], -r[0]), taus / ll)
    from_next = term(has_next, (-r[1], r[0]), taus_next / ll)
    fe = (jnp.zeros_like(taus), -(ln.table["mass"] * model.GRAVITY))
    return tuple(
        (((f + a) + b) + c) + d
        for f, a, b, c, d in zip(
            fe, from_prev, own_prev, own_next, from_next, strict=True
        )
    )


def _joint_inputs(ln: Lanes, index):
    """The ``x`` of ``chain._joint_backward`` for joint ``index`` < 9."""
    nxt = index + 1

    def flag(row, i):
        return ln.at(row, i) > 0.5

    return (
        plgpu.load(ln.table_ref.at[i32(TX["mass"]), index]),
        (ln.at("aw_x", index), ln.at("aw_y", index)),
        (ln.at("fe_x", index), ln.at("fe_y", index)),
        (ln.at("r_x", index), ln.at("r_y", index)),
        (ln.at("l_x", index), ln.at("l_y", index)),
        ln.at("e", index),
        ln.at("proper", nxt),
        flag("led", index),
        flag("led", nxt),
        flag("active", index),
        flag("active", nxt),
    )


def _store_coefs(ln: Lanes, index, c: chain._Backward):
    for name, n in _COEFS:
        for k in range(n):
            ln.set_at(f"{name}{k}", index, getattr(c, name)[k])
    for name in _COEF_SCALARS:
        ln.set_at(name, index, getattr(c, name))


def _load_coefs(ln: Lanes, index) -> dict:
    out = {
        name: tuple(ln.at(f"{name}{k}", index) for k in range(n)) for name, n in _COEFS
    }
    return out | {name: ln.at(name, index) for name in _COEF_SCALARS}


def solve(ln: Lanes, px, py, vx, vy, cons: Constraints, taus, impact) -> Solution:
    """:func:`chain.solve` on lanes: the same terms, the recursions as loops."""
    dtype = px.dtype
    # Two shifts: +1 for the links, then -1 for everything that needs the
    # previous link's values.
    lk, (dvx, dvy), (taus_next,) = links(ln, px, py, (vx, vy), (taus,))
    r, big_l, dx = lk.r, lk.big_l, lk.dx
    dv = (dvx, dvy)
    per_link = _per_link(ln, big_l, dv)
    rpx, rpy, taus_prev, per_link_prev = ln.shift([*r, taus, per_link], -1)
    fe = _external_forces(ln, r, (rpx, rpy), taus, taus_prev, taus_next)
    fe = tuple(jnp.where(impact, 0.0, jnp.where(ln.real, f, 0.0)) for f in fe)

    ll = ln.table["ll"]
    cent = _dot(dv, dv) / ll
    compens = (_dot(dx, r) - ll) / (_CT * _CT) + (_dot(r, dv) * 2) / _CT
    e = jnp.where(impact | ~ln.link, 0.0, cent + compens)

    arcs = _arcs(ln, r, (rpx, rpy))
    arc_v = _rates(ln, per_link, per_link_prev)
    e_arc = geometry.standardized_arc(arcs - jnp.where(cons.stiff, cons.arc_w, 0.0))
    stiff_acc = -e_arc / (_CT * _CT) - arc_v * 2 / _CT
    stiff_acc = jnp.where(impact, 0.0, stiff_acc)
    proper = jnp.where(cons.stiff, stiff_acc, cons.alpha_w)
    # active[1:].at[-1].set(False): joint 9 never counts as active.
    active = (cons.stiff | cons.const_acc) & (ln.lane < N - 1)

    ln.barrier()  # earlier loops' reads of these rows are done
    for name, v in (
        ("aw_x", cons.lead_acc[0]),
        ("aw_y", cons.lead_acc[1]),
        ("fe_x", fe[0]),
        ("fe_y", fe[1]),
        ("r_x", r[0]),
        ("r_y", r[1]),
        ("l_x", big_l[0]),
        ("l_y", big_l[1]),
        ("e", e),
        ("proper", proper),
        ("led", cons.led.astype(dtype)),
        ("active", active.astype(dtype)),
    ):
        ln.put(name, v)
    ln.barrier()

    # ---- backwards: joint 9 (AJoint 1.1 / 1.3), then 8..0
    zero = jnp.zeros((), dtype)
    one = jnp.ones((), dtype)
    zv, zm = (zero, zero), (zero,) * 4
    eye = (one, zero, zero, one)
    last_i = i32(N - 1)
    m = float(model.MASSES[N - 1])
    aw = (ln.at("aw_x", last_i), ln.at("aw_y", last_i))
    fe9 = (ln.at("fe_x", last_i), ln.at("fe_y", last_i))
    v11 = chain._Backward(zm, aw, zm, zv, zv, zv, zv, zv, zero, zero, zero, zero)
    v13 = chain._Backward(
        chain._mdiv(eye, m), chain._vdiv(fe9, m), zm, zv, zv, zv, zv, zv, *[zero] * 4
    )
    last = chain._select(ln.at("led", last_i) > 0.5, v11, v13)
    _store_coefs(ln, last_i, last)

    # Both loops load the next joint's scalars one iteration ahead (in the
    # carry), so the scratch's latency overlaps the current joint's arithmetic.
    def backward(k, carry):
        nxt, x = carry
        j = i32(N - 2) - k
        x_ahead = _joint_inputs(ln, jnp.maximum(j - 1, 0))
        m, *_, led, led_1, act, act_1 = x
        # Only the variant the dispatch picks is computed (the port evaluates
        # all seven and selects). Zeros from the data, not literals: a
        # branch of a Triton ``cond`` cannot return a constant.
        zero = m * 0.0
        shared = chain._shared(nxt, x)._replace(
            zero=zero,
            zv=(zero, zero),
            zm=(zero,) * 4,
            eye=(zero + 1.0, zero, zero, zero + 1.0),
        )
        branches = [lambda v=v: v(nxt, x, shared) for v in chain.VARIANTS]
        out = lax.switch(chain.variant_index(led, led_1, act, act_1), branches)
        _store_coefs(ln, j, out)
        return out, x_ahead

    first = _joint_inputs(ln, i32(N - 2))
    lax.fori_loop(i32(0), i32(N - 1), backward, (last, first))
    ln.barrier()

    # ---- forwards
    def forward(j, carry):
        fdx, fdy, tau, c = carry
        fd = (fdx, fdy)
        c_ahead = _load_coefs(ln, jnp.minimum(j + 1, N - 1))
        acc = chain._vadd(
            chain._vadd(chain._mv(c["A"], fd), chain._vmul(c["Bw"], tau)), c["b"]
        )
        for name, v in (
            ("acc_x", acc[0]),
            ("acc_y", acc[1]),
            ("tau_w", tau),
            ("fd_x", fdx),
            ("fd_y", fdy),
        ):
            ln.set_at(name, j, v)
        fd_n = chain._vadd(
            chain._vadd(chain._mv(c["C"], fd), chain._vmul(c["Dw"], tau)), c["d"]
        )
        tau_n = (chain._vdot(c["G"], fd) + c["Hw"] * tau) + c["H"]
        return fd_n[0], fd_n[1], tau_n, c_ahead

    start = (zero, zero, zero, _load_coefs(ln, i32(0)))
    lax.fori_loop(i32(0), i32(N), forward, start)
    ln.barrier()
    fd_y = ln.row("fd_y")
    fi_y = jnp.where(ln.real, (fe[1] + fd_y) - ln.row_next("fd_y"), 0.0)
    return Solution(
        acc=(ln.row("acc_x"), ln.row("acc_y")),
        acc_next=(ln.row_next("acc_x"), ln.row_next("acc_y")),
        tau_w=ln.row("tau_w"),
        fi_y=fi_y,
        links=lk,
        dv=dv,
        arcs=arcs,
        arc_v=arc_v,
    )


def step_forward(px, py, vx, vy, ax, ay, dt):
    """``events._step_forward`` per component."""
    px, vx = events._step_forward(px, vx, ax, dt)
    py, vy = events._step_forward(py, vy, ay, dt)
    return px, py, vx, vy
