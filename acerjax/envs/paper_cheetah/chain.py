"""The O(n) constraint solve of dotRL's joint chain (``AJoints.cs``).

``solve`` is ``A2D.Calculate2ndDerivatives`` (Manipulators.cs:231-269): the
external forces (gravity, joint torques), then one pass from the last joint to
the first (``CalculateBackwards``: each joint expresses its acceleration, the
force on the next link and the next joint's constraint torque as affine
functions of the force ``Fd`` from the previous link), then one pass forwards
(``CalculateForward``) that evaluates them. Joints can be

- led: prescribed acceleration ``aW`` (standing on the ground: ``aW = 0``;
  plunging into it during a ground impact: ``aW = -v``),
- stiff: the relative arc is held at ``ArcW`` by a Baumgarte term (always
  stiff joints 4 and 5, or a joint at its arc limit),
- of constant arc acceleration ``AlphaW`` (a joint during an arc impact).

Links hold their nominal length by the Baumgarte terms of
``GetCentripetalAcc``. With ``impact`` the solve gives velocity jumps instead
of accelerations (no gravity, torques or Baumgarte terms).

Every expression keeps the C# operand order (``a * b * c`` as written), so
results agree with the original to rounding; XLA's fused multiply-adds and
its ``asin``/``acos`` still make them differ in the last bits. The 10-joint
backward recursion is a ``lax.scan`` over joints 8..0: unrolled, XLA fuses
the whole chain into per-output expressions that recompute every shared
term (measured on CPU: 266 µs per solve and 52 s to compile, against 64 µs
and 7 s for the scan). Per-joint variants are all computed and selected with
``where``, so the solve vectorises under ``vmap``.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from acerjax.envs.paper_cheetah import model
from acerjax.envs.paper_cheetah.geometry import (
    dot,
    joint_arc_velocities,
    joint_arcs,
    links,
    standardized_arc,
)

N = model.N_JOINTS
_CT = model.COMPENSATION_TIME
_NE = model.NUMERIC_ERROR


# ------------------------------------------------------------------- forces


def external_forces(pos: jax.Array, taus: jax.Array) -> jax.Array:
    """``[10, 2]`` Fe: gravity plus joint torques ``taus [10]`` (UpdateFeTorch).

    A torque τ at joint i acts on its two links as forces ±τ/l perpendicular to
    them (l the nominal length). Summed in the C# order: gravity, then joints
    0..9, so joint j gets the terms of j-1, j (two) and j+1 in that order.
    """
    r, _ = links(pos)
    ll = jnp.asarray(model.LINK_LENGTHS, pos.dtype)
    left = jnp.stack([-r[:, 1], r[:, 0]], axis=-1)  # r.TurnedLeft()
    right = jnp.stack([r[:, 1], -r[:, 0]], axis=-1)  # r.TurnedRight()
    zero = jnp.zeros((1, 2), pos.dtype)
    # link k = (j-1) for the PrevLink terms, k = j for the NextLink terms.
    from_prev = jnp.concatenate([zero, left * (taus[:-1] / ll)[:, None]])
    own_prev = jnp.concatenate([zero, right * (taus[1:] / ll)[:, None]])
    own_next = jnp.concatenate([right * (taus[:-1] / ll)[:, None], zero])
    from_next = jnp.concatenate([left * (taus[1:] / ll)[:, None], zero])
    masses = jnp.asarray(model.MASSES, pos.dtype)
    fe = jnp.stack([jnp.zeros(N, pos.dtype), -(masses * model.GRAVITY)], axis=-1)
    return (((fe + from_prev) + own_prev) + own_next) + from_next


# ------------------------------------------------------------------- the solve


class Constraints(NamedTuple):
    """Which joints are constrained, and how (all ``[10]`` unless noted).

    Attributes:
      led: bool, the joint's acceleration is prescribed.
      lead_acc: ``[10, 2]`` the prescribed acceleration (used where ``led``).
      stiff: bool, the relative arc is held at ``arc_w``.
      arc_w: the target arc [rad] (used where ``stiff``).
      const_acc: bool, the relative arc acceleration is ``alpha_w``.
      alpha_w: [rad/s^2] (used where ``const_acc``).
    """

    led: jax.Array
    lead_acc: jax.Array
    stiff: jax.Array
    arc_w: jax.Array
    const_acc: jax.Array
    alpha_w: jax.Array


class Solution(NamedTuple):
    """One solve's results.

    Attributes:
      acc: ``[10, 2]`` joint accelerations (velocity jumps under ``impact``).
      tau_w: ``[10]`` constraint torque of each joint (TauW).
      fe: ``[10, 2]`` external forces.
      fd: ``[10, 2]`` force from the previous link (Fd; 0 at joint 0).
    """

    acc: jax.Array
    tau_w: jax.Array
    fe: jax.Array
    fd: jax.Array


def _vadd(a, b):
    return (a[0] + b[0], a[1] + b[1])


def _vsub(a, b):
    return (a[0] - b[0], a[1] - b[1])


def _vneg(a):
    return (-a[0], -a[1])


def _vmul(a, s):
    return (a[0] * s, a[1] * s)


def _vdiv(a, s):
    return (a[0] / s, a[1] / s)


def _vdot(a, b):
    return a[0] * b[0] + a[1] * b[1]


def _mv(m, v):  # AMatrix2x2 * AVector2D
    return (m[0] * v[0] + m[1] * v[1], m[2] * v[0] + m[3] * v[1])


def _vm(v, m):  # AVector2D * AMatrix2x2 (row vector)
    return (v[0] * m[0] + v[1] * m[2], v[0] * m[1] + v[1] * m[3])


def _outer(a, b):  # a | b
    return (a[0] * b[0], a[0] * b[1], a[1] * b[0], a[1] * b[1])


def _msub(a, b):
    return tuple(x - y for x, y in zip(a, b, strict=True))


def _mdiv(a, s):
    return tuple(x / s for x in a)


def _sel(c, a, b):
    return tuple(jnp.where(c, x, y) for x, y in zip(a, b, strict=True))


class _Backward(NamedTuple):
    # Coefficients of one joint after CalculateBackwards (AJoints.cs fields).
    A: tuple  # noqa: N815
    b: tuple
    C: tuple  # noqa: N815
    d: tuple
    Bw: tuple  # noqa: N815
    Dw: tuple  # noqa: N815
    P: tuple  # noqa: N815
    G: tuple  # noqa: N815
    Qw: jax.Array  # noqa: N815
    Q: jax.Array  # noqa: N815
    Hw: jax.Array  # noqa: N815
    H: jax.Array  # noqa: N815


def _select(c, x: _Backward, y: _Backward) -> _Backward:
    out = []
    for fx, fy in zip(x, y, strict=True):
        out.append(_sel(c, fx, fy) if isinstance(fx, tuple) else jnp.where(c, fx, fy))
    return _Backward(*out)


def _k_solve(k0, k1, k3, k4, k5, k6, k8, k9):
    k11 = k5 * k1 - k0 * k6
    k14 = (k6 * k3 - k1 * k8) / k11
    k15 = (k0 * k8 - k5 * k3) / k11
    k16 = (k4 * k6 - k1 * k9) / k11
    k17 = (k0 * k9 - k5 * k4) / k11
    return k11, k14, k15, k16, k17


class _Shared(NamedTuple):
    # Terms every CalculateBackwards variant of joint j may use.
    zero: jax.Array
    zv: tuple
    zm: tuple
    eye: tuple
    a1r: tuple  # A_{j+1} r
    a1l: tuple  # A_{j+1} L
    la1: tuple  # L A_{j+1}


def _shared(nxt: _Backward, x) -> _Shared:
    m, _, _, r, big_l, *_ = x
    dtype = m.dtype
    zero = jnp.zeros((), dtype)
    one = jnp.ones((), dtype)
    a_1 = nxt.A
    return _Shared(
        zero=zero,
        zv=(zero, zero),
        zm=(zero, zero, zero, zero),
        eye=(one, zero, zero, one),
        a1r=_mv(a_1, r),
        a1l=_mv(a_1, big_l),
        la1=_vm(big_l, a_1),
    )


def _v11(nxt: _Backward, x, s: _Shared) -> _Backward:
    """AJoint 1.1: led, next led."""
    aw = x[1]
    zero, zv, zm = s.zero, s.zv, s.zm
    return _Backward(zm, aw, zm, zv, zv, zv, zv, zv, zero, zero, zero, zero)


def _v12(nxt: _Backward, x, s: _Shared) -> _Backward:
    """AJoint 1.2: led, next free."""
    _, aw, _, r, _, e, *_ = x
    zero, zv, zm = s.zero, s.zv, s.zm
    scale = _vdot(r, s.a1r)
    d12 = _vmul(r, ((_vdot(r, aw) - _vdot(r, nxt.b)) - e) / scale)
    d12 = _sel(scale * scale > _NE * _NE, d12, zv)
    return _Backward(zm, aw, zm, d12, zv, zv, zv, zv, zero, zero, zero, zero)


def _v14(nxt: _Backward, x, s: _Shared) -> _Backward:
    """AJoint 1.4: free joint inside the chain."""
    m, _, fe, r, _, e, *_ = x
    zero, zv = s.zero, s.zv
    rrt = _outer(r, r)
    scala = 1.0 + _vdot(_vm(_vmul(r, m), nxt.A), r)
    a14 = _msub(_mdiv(s.eye, m), _mdiv(rrt, m * scala))
    rb_e = _vdot(r, nxt.b) + e
    b14 = _vadd(_mv(a14, fe), _vmul(r, rb_e / scala))
    c14 = _mdiv(rrt, scala)
    d14 = _vsub(_mv(c14, fe), _vmul(r, m * rb_e / scala))
    return _Backward(a14, b14, c14, d14, zv, zv, zv, zv, zero, zero, zero, zero)


def _v32(nxt: _Backward, x, s: _Shared) -> _Backward:
    """AJointActive 3.2: led, next not active (or ending)."""
    _, aw, _, r, big_l, e, *_ = x
    zero, zv, zm = s.zero, s.zv, s.zm
    b_1 = nxt.b
    scala = _vdot(r, s.a1r)
    ok = jnp.abs(scala) > _NE
    dw32 = _sel(ok, _vsub(big_l, _vmul(r, _vdot(r, s.a1l) / scala)), zv)
    d32 = _sel(ok, _vdiv(_vmul(r, _vdot(r, _vsub(aw, b_1)) - e), scala), zv)
    qw32 = _vdot(s.la1, dw32) - _vdot(big_l, zv)
    q32 = (_vdot(s.la1, d32) + _vdot(big_l, b_1)) - _vdot(big_l, aw)
    return _Backward(zm, aw, zm, d32, zv, dw32, zv, zv, qw32, q32, zero, zero)


def _v33(nxt: _Backward, x, s: _Shared) -> _Backward:
    """AJointActive 3.3: free, next not active (or ending)."""
    m, _, fe, r, big_l, e, *_ = x
    zero, zv = s.zero, s.zv
    b_1, la1 = nxt.b, s.la1
    scala = (_vdot(r, s.a1r) * m) + 1
    c33 = _outer(r, _vdiv(r, scala))
    dw33 = _vsub(big_l, _vmul(r, (_vdot(r, s.a1l) * m) / scala))
    d33 = _vdiv(_vmul(r, _vdot(r, fe) - (_vdot(r, b_1) + e) * m), scala)
    a33 = _mdiv(_msub(s.eye, c33), m)
    bw33 = _vdiv(dw33, -m)
    b33 = _vdiv(_vsub(fe, d33), m)
    p33 = _vsub(_vm(la1, c33), _vm(big_l, a33))
    qw33 = _vdot(la1, dw33) - _vdot(big_l, bw33)
    q33 = (_vdot(la1, d33) + _vdot(big_l, b_1)) - _vdot(big_l, b33)
    return _Backward(a33, b33, c33, d33, bw33, dw33, p33, zv, qw33, q33, zero, zero)


def _v31(nxt: _Backward, x, s: _Shared) -> _Backward:
    """AJointActive 3.1: led, next active."""
    _, aw, _, r, big_l, e, alpha_1, *_ = x
    zv, zm = s.zv, s.zm
    a1r, a1l, la1 = s.a1r, s.a1l, s.la1
    b_1, p_1, qw_1, q_1, bw_1 = nxt.b, nxt.P, nxt.Qw, nxt.Q, nxt.Bw
    lbw1 = _vdot(big_l, bw_1)
    la1l = _vdot(big_l, a1l)
    k0 = _vdot(_vneg(r), a1r)
    k1 = _vdot(r, a1l) - _vdot(r, bw_1)
    k3 = _vdot(_vneg(r), a1l)
    k4 = (_vdot(r, aw) - _vdot(r, b_1)) - e
    k5 = _vdot(p_1, r) - _vdot(big_l, a1r)
    k6 = ((_vdot(_vneg(p_1), big_l) + qw_1) + la1l) - lbw1
    k8 = _vdot(p_1, big_l) - la1l
    k9 = ((q_1 - _vdot(big_l, b_1)) + _vdot(big_l, aw)) - alpha_1
    k11 = k5 * k1 - k0 * k6
    # 3.1.1: force and torque not both determined; drop an equation.
    degenerate = jnp.abs(k11) < _NE * 2
    eq1 = jnp.abs(k0) + jnp.abs(k1)
    eq2 = jnp.abs(k5) + jnp.abs(k6)
    drop1 = degenerate & ((eq1 < _NE) | (eq1 < eq2))
    drop2 = degenerate & ((eq2 < _NE) | (eq2 <= eq1))
    k0 = jnp.where(drop1, 1.0, k0)
    k1, k3, k4 = (jnp.where(drop1, 0.0, k) for k in (k1, k3, k4))
    k6 = jnp.where(drop2, 1.0, k6)
    k5, k8, k9 = (jnp.where(drop2, 0.0, k) for k in (k5, k8, k9))
    _, k14, k15, k16, k17 = _k_solve(k0, k1, k3, k4, k5, k6, k8, k9)
    dw31 = _vsub(_vadd(_vmul(r, k14), big_l), _vmul(big_l, k15))
    d31 = _vsub(_vmul(r, k16), _vmul(big_l, k17))
    qw31 = _vdot(la1, dw31) + lbw1 * k15
    q31 = ((_vdot(la1, d31) + lbw1 * k17) + _vdot(big_l, b_1)) - _vdot(big_l, aw)
    return _Backward(zm, aw, zm, d31, zv, dw31, zv, zv, qw31, q31, k15, k17)


def _v34(nxt: _Backward, x, s: _Shared) -> _Backward:
    """AJointActive 3.4: free, next active."""
    m, _, fe, r, big_l, e, alpha_1, *_ = x
    a1r, a1l, la1 = s.a1r, s.a1l, s.la1
    b_1, p_1, qw_1, q_1, bw_1 = nxt.b, nxt.P, nxt.Qw, nxt.Q, nxt.Bw
    lbw1 = _vdot(big_l, bw_1)
    la1l = _vdot(big_l, a1l)
    lsq = _vdot(big_l, big_l)
    k0 = 1.0 / -m - _vdot(r, a1r)
    k1 = _vdot(r, a1l) - _vdot(r, bw_1)
    k2 = _vdiv(r, m)
    k3 = _vdot(_vneg(r), a1l)
    k4 = ((_vdot(r, fe) / m) - _vdot(r, b_1)) - e
    k5 = _vdot(p_1, r) - _vdot(big_l, a1r)
    k6 = (((_vdot(_vneg(p_1), big_l) + qw_1) + la1l) - lbw1) + lsq / m
    k7 = _vdiv(big_l, m)
    k8 = (_vdot(p_1, big_l) - la1l) - lsq / m
    k9 = ((q_1 - _vdot(big_l, b_1)) + _vdot(big_l, fe) / m) - alpha_1
    k11, k14, k15, k16, k17 = _k_solve(k0, k1, k3, k4, k5, k6, k8, k9)
    k12 = _vdiv(_vsub(_vmul(k2, k6), _vmul(k7, k1)), k11)
    k13 = _vdiv(_vsub(_vmul(k7, k0), _vmul(k2, k5)), k11)
    c34 = _msub(_outer(r, k12), _outer(big_l, k13))
    dw34 = _vsub(_vadd(_vmul(r, k14), big_l), _vmul(big_l, k15))
    d34 = _vsub(_vmul(r, k16), _vmul(big_l, k17))
    a34 = _mdiv(_msub(s.eye, c34), m)
    bw34 = _vdiv(dw34, -m)
    b34 = _vdiv(_vsub(fe, d34), m)
    p34 = _vsub(_vadd(_vm(la1, c34), _vmul(k13, lbw1)), _vm(big_l, a34))
    qw34 = (_vdot(la1, dw34) + lbw1 * k15) - _vdot(big_l, bw34)
    q34 = ((_vdot(la1, d34) + lbw1 * k17) + _vdot(big_l, b_1)) - _vdot(big_l, b34)
    return _Backward(a34, b34, c34, d34, bw34, dw34, p34, k13, qw34, q34, k15, k17)


# The CalculateBackwards variants, in the order :func:`variant_index` numbers them.
VARIANTS = (_v11, _v12, _v14, _v31, _v32, _v33, _v34)


def variant_index(led, led_1, act, act_1):
    """Which of :data:`VARIANTS` the C# dispatch picks for joint j (int32).

    ``led``/``act``: joint j is led / active; ``led_1``/``act_1``: joint j+1.
    Integer arithmetic on the flags (no selects between constants, which
    Triton's lowering mistypes).
    """
    led, led_1, act, act_1 = (
        jnp.asarray(f).astype(jnp.int32) for f in (led, led_1, act, act_1)
    )
    passive = 2 - led - led * led_1  # 1.1, 1.2, 1.4
    active = 5 - led + act_1 - 2 * led * act_1  # 3.1, 3.2, 3.3, 3.4
    either = jnp.maximum(act, act_1)
    return either * active + (1 - either) * passive


def _joint_backward(nxt: _Backward, x) -> _Backward:
    """CalculateBackwards of one joint j < 9 given joint j+1's coefficients.

    All variants are evaluated and the C# dispatch picks one (AJoints.cs:
    AJointActive.PrvCalculateBackwards 3.1-3.4, falling back to
    AJoint.PrvCalculateBackwards 1.1/1.2/1.4 when neither j nor j+1 is active).
    Joint 9 is never active, so for j = 8 only 3.2/3.3 can be picked.
    ``x``: ``(m, aw, fe, r, L, e, alpha_1, led, led_1, act, act_1)``.
    """
    *_, led, led_1, act, act_1 = x
    s = _shared(nxt, x)
    v11, v12, v14, v31, v32, v33, v34 = (v(nxt, x, s) for v in VARIANTS)
    passive = _select(led & led_1, v11, _select(led, v12, v14))
    active_coefs = _select(
        led & act_1, v31, _select(led, v32, _select(act_1, v34, v33))
    )
    return _select(act | act_1, active_coefs, passive)


def solve(
    pos: jax.Array,
    vel: jax.Array,
    cons: Constraints,
    taus: jax.Array,
    impact: jax.Array,
) -> Solution:
    """Calculate2ndDerivatives: accelerations and constraint torques of the chain.

    Args:
      pos, vel: ``[10, 2]`` joint positions and velocities.
      cons: the joints' constraints.
      taus: ``[10]`` joint torques [N m] (ignored under ``impact``).
      impact: ``()`` bool. False: ``Calculate2ndDerivatives(true, taus, false)``
        (gravity, torques, Baumgarte terms). True: the impact solve
        ``(false, null, true)``: no forces, stiff joints keep their arc rate.

    Returns:
      :class:`Solution`.
    """
    dtype = pos.dtype
    zero = jnp.zeros((), dtype)
    one = jnp.ones((), dtype)
    zv = (zero, zero)
    zm = (zero, zero, zero, zero)
    eye = (one, zero, zero, one)

    r_arr, l_arr = links(pos)
    fe_arr = jnp.where(impact, jnp.zeros_like(pos), external_forces(pos, taus))

    # GetCentripetalAcc of joint j (its NextLink): 0 under impact.
    ll = jnp.asarray(model.LINK_LENGTHS, dtype)
    dv = vel[1:] - vel[:-1]
    dx = pos[1:] - pos[:-1]
    cent = dot(dv, dv) / ll
    compens = (dot(dx, r_arr) - ll) / (_CT * _CT) + (dot(r_arr, dv) * 2) / _CT
    e_arr = jnp.where(impact, jnp.zeros_like(ll), cent + compens)

    # GetProperArcAcceleration of joint j (used by j-1 when j is active).
    e_arc = standardized_arc(joint_arcs(pos) - jnp.where(cons.stiff, cons.arc_w, 0.0))
    e_darc = joint_arc_velocities(pos, vel)
    stiff_acc = -e_arc / (_CT * _CT) - e_darc * 2 / _CT
    stiff_acc = jnp.where(impact, jnp.zeros_like(stiff_acc), stiff_acc)
    proper = jnp.where(cons.stiff, stiff_acc, cons.alpha_w)
    active = cons.stiff | cons.const_acc

    # ---- backwards: joint 9 (IsEnding: AJoint variants 1.1 / 1.3), then 8..0
    m = float(model.MASSES[N - 1])
    aw = (cons.lead_acc[N - 1, 0], cons.lead_acc[N - 1, 1])
    fe = (fe_arr[N - 1, 0], fe_arr[N - 1, 1])
    v11 = _Backward(zm, aw, zm, zv, zv, zv, zv, zv, zero, zero, zero, zero)
    v13 = _Backward(_mdiv(eye, m), _vdiv(fe, m), zm, zv, zv, zv, zv, zv, *[zero] * 4)
    last = _select(cons.led[N - 1], v11, v13)

    xs = (
        jnp.asarray(model.MASSES[:-1], dtype),
        (cons.lead_acc[:-1, 0], cons.lead_acc[:-1, 1]),
        (fe_arr[:-1, 0], fe_arr[:-1, 1]),
        (r_arr[:, 0], r_arr[:, 1]),
        (l_arr[:, 0], l_arr[:, 1]),
        e_arr,
        proper[1:],
        cons.led[:-1],
        cons.led[1:],
        active[:-1],
        active[1:].at[-1].set(False),
    )

    def body(nxt, x):
        out = _joint_backward(nxt, x)
        return out, out

    _, inner = jax.lax.scan(body, last, xs, reverse=True)
    coefs = [jax.tree.map(lambda a, j=j: a[j], inner) for j in range(N - 1)] + [last]

    # ---- forwards
    fd = zv
    tau = zero
    accs, taus_w, fds = [], [], []
    for j in range(N):
        c = coefs[j]
        accs.append(_vadd(_vadd(_mv(c.A, fd), _vmul(c.Bw, tau)), c.b))
        taus_w.append(tau)
        fds.append(fd)
        fd, tau = (
            _vadd(_vadd(_mv(c.C, fd), _vmul(c.Dw, tau)), c.d),
            (_vdot(c.G, fd) + c.Hw * tau) + c.H,
        )
    return Solution(
        acc=jnp.stack([jnp.stack(a) for a in accs]),
        tau_w=jnp.stack(taus_w),
        fe=fe_arr,
        fd=jnp.stack([jnp.stack(f) for f in fds]),
    )
