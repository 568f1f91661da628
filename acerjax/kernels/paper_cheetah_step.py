"""One control step of the paper's half-cheetah for a batch, in one Pallas kernel.

Fuses :func:`acerjax.envs.paper_cheetah.walker.control_step` — 10 sub-steps
of StabilizedPD torques, each integrated by the event-driven ``GoAhead``
(halvings, roll-back to the earliest contact or arc-limit event, impulses,
lift-off, the active-set loop, one chain solve per trip) — into a single
launch. The XLA reference runs its event loop as one ``lax.while_loop``
whose trips are several kernels each, and under ``vmap`` every environment
waits for the batch's slowest; here each program steps its own environment
through its own trips.

Grid: one program per environment, ``num_warps`` warps (default 1). Inside a
program the walker lives in registers as ``[16]`` lane vectors (joint j on
lane j, :mod:`acerjax.kernels.paper_cheetah_lanes`), the pending-interval
stack as a ``[64]`` vector; the while loop over trips is the reference's
``events._trip`` stage by stage on that layout, with the same caps and the
same ``capped`` flag. Neighbour access and the chain's two recursions go
through the program's rows of a scratch buffer (5.8 kB per environment, L2
resident up to a few thousand environments), so the state crosses HBM once
each way per control step (≈ 2 kB packed) and nothing per trip.

Same arithmetic as the reference, term by term and in its operand order;
rounding differs only where the compilers contract multiply-adds or their
``asin``/``acos``/``atan`` differ (interpret mode on a CPU agrees with the
XLA port to 5e-15 m in positions and 1e-11 m/s² in accelerations, with the
same flags and counts: ``tests/envs/paper_cheetah/test_kernel.py``).
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jax.experimental import pallas as pl
from jax.experimental.pallas import triton as plgpu

from acerjax.envs.paper_cheetah import events, model
from acerjax.envs.paper_cheetah.walker import (
    DEFAULT_CAPS,
    ControlParams,
    StepInfo,
    WalkerState,
)
from acerjax.kernels import paper_cheetah_lanes as pl_lanes
from acerjax.kernels.paper_cheetah_lanes import LANES, Lanes, N, i32

_S = 64  # stack lanes: events.STACK_SIZE padded to a power of two
_INIT, _LIFT, _RELEASE, _COMMIT = 0, 1, 2, 3
_PRE, _POST, _IMPACT, _AFTER_IMPACT = 0, 1, 2, 3
_BIG = 1 << 20  # beyond every flat check index

# Packed per-environment input and output rows, [rows, 16] each.
_IN_F = ("px", "py", "vx", "vy", "ax", "ay", "tau_w", "action", "max_taus", "misc")
_IN_I = ("standing", "activity", "misc")
_OUT_F = ("px", "py", "vx", "vy", "ax", "ay", "tau_w", "misc")
_OUT_I = ("standing", "activity", "misc")
# Lanes of the misc rows.
_MISC_IN_F = ("real_time", "kp", "kd", "tau_penalty")
_MISC_IN_I = ("ax_set", "active_set_iterations", "stack_depth", "trips")
_MISC_OUT_F = ("real_time", "clip_penalty")
_MISC_OUT_I = ("ax_set", "substeps", "halvings", "events", "capped", "trips")


class _Carry(NamedTuple):
    """``events._Carry`` on lanes: [16] vectors, the [64] stack, scalars."""

    px: jax.Array
    py: jax.Array
    vx: jax.Array
    vy: jax.Array
    accx: jax.Array
    accy: jax.Array
    tau_w: jax.Array
    fi_y: jax.Array
    standing: jax.Array  # bool
    activity: jax.Array  # int32
    nns: jax.Array
    nna: jax.Array
    ax_set: jax.Array  # () bool
    real_time: jax.Array
    trial_standing: jax.Array
    trial_activity: jax.Array
    mode: jax.Array
    joint: jax.Array
    iteration: jax.Array
    impact: jax.Array
    grounded0: jax.Array
    location0: jax.Array
    phase: jax.Array
    axx: jax.Array
    axy: jax.Array
    stack: jax.Array  # [64]
    sp: jax.Array
    plunge: jax.Array
    plunge_awx: jax.Array
    plunge_awy: jax.Array
    clench: jax.Array
    clench_alpha: jax.Array
    substep: jax.Array
    taus: jax.Array
    clip_penalty: jax.Array
    substeps: jax.Array
    halvings: jax.Array
    events: jax.Array
    capped: jax.Array
    done: jax.Array
    trips: jax.Array


class _Env(NamedTuple):
    """What a program reads once: the action, the control law, the caps."""

    action: jax.Array  # [16], action[i] at lane p[i]
    max_taus: jax.Array  # [16], likewise
    kp: jax.Array
    kd: jax.Array
    tau_penalty: jax.Array
    cap_iterations: jax.Array
    cap_depth: jax.Array
    cap_trips: jax.Array


def _constraints(ln: Lanes, c: _Carry) -> pl_lanes.Constraints:
    """``events.constraints``: the chain's constraints for the trial flags."""
    plunging = ln.lane == c.plunge
    clenching = ln.lane == c.clench
    limit_arc = jnp.where(c.trial_activity == 1, ln.table["lo0"], ln.table["hi0"])
    return pl_lanes.Constraints(
        led=c.trial_standing,
        lead_acc=(
            jnp.where(plunging, c.plunge_awx, 0.0),
            jnp.where(plunging, c.plunge_awy, 0.0),
        ),
        stiff=(ln.always | ((c.trial_activity != 0) & ~clenching)) & ln.real,
        arc_w=jnp.where(ln.always, ln.table["always_arc_w"], limit_arc),
        const_acc=clenching,
        alpha_w=jnp.where(clenching, c.clench_alpha, 0.0),
    )


def _substep_torques(ln: Lanes, env: _Env, px, py, vx, vy, substep, penalty):
    """``events._substep_torques``: torques, the penalty so far, the sub-step dt."""
    dt = ln.pick(ln.table["substep_dt"], substep)
    taus, excess = pl_lanes.torques(
        ln, px, py, vx, vy, env.action, env.max_taus, env.kp, env.kd
    )
    for p in model.ACTUATED:  # joint by joint, in the C# order
        penalty = (
            penalty - ln.pick(excess, p) * env.tau_penalty * dt / model.EXTERNAL_DT
        )
    return taus, penalty, dt


def _max_timespan(ln: Lanes, sol, accx, accy, axx, axy):
    """``events._max_timespan`` on the trip's pose (the solve's links)."""
    dvx, dvy = sol.dv
    lx, ly = sol.links.big_l
    arc_v = jnp.where(ln.link, jnp.abs(dvx * lx + dvy * ly), 0.0)
    max_arc_v = jnp.maximum(1e-20, jnp.max(arc_v))
    dax, day = accx - axx, accy - axy
    norm = jnp.where(ln.real, jnp.sqrt(dax * dax + day * day), 0.0)
    max_da = jnp.maximum(1e-20, jnp.max(norm))
    return jnp.minimum(
        model.AX_MAX_DELTA_V / max_da, model.MAX_LINK_ARC_PER_STEP / max_arc_v
    )


def _find_event(ln: Lanes, c: _Carry, sol, arc_a):
    """``events._find_event``: (ε, joint, kind), ties to the first (joint, kind)."""
    lo, hi = ln.table["lo"], ln.table["hi"]
    arc, arc_v = sol.arcs, sol.arc_v
    free = ~ln.always & (c.activity == 0) & ln.real
    y, vy, ay = c.py, c.vy, c.accy
    ground = ~c.standing & (y < 0) & (vy < 0) & ln.real
    upper = free & (arc > hi) & (arc_v > 0)
    lower = free & (arc < lo) & (arc_v < 0)
    kinds = (
        jnp.where(ground, events.time_after_impact(y, vy, ay), -jnp.inf),
        jnp.where(upper, events.time_after_impact(hi - arc, -arc_v, -arc_a), -jnp.inf),
        jnp.where(lower, events.time_after_impact(arc - lo, arc_v, arc_a), -jnp.inf),
    )
    kinds = [jnp.where(jnp.isnan(e), -jnp.inf, e) for e in kinds]
    best = jnp.maximum(
        jnp.maximum(jnp.max(kinds[0]), jnp.max(kinds[1])), jnp.max(kinds[2])
    )
    first = _BIG
    for k, e in enumerate(kinds):  # argmax: the first flat index 3 j + k
        first = jnp.minimum(first, jnp.min(jnp.where(e == best, 3 * ln.lane + k, _BIG)))
    return best, first // 3, first % 3 + 1


def _scan_active_set(ln: Lanes, c: _Carry, cursor, arc_acc):
    """``events._scan_active_set``: the first firing check from ``cursor`` on."""
    plunging = ln.lane == c.plunge
    clenching = ln.lane == c.clench
    early = c.iteration < N
    lift = (
        ~plunging & c.standing & early & (c.nns < 4) & (c.fi_y > model.ZERO_THRESHOLD)
    )
    release = (
        ~ln.always
        & ~clenching
        & (c.activity != 0)
        & early
        & (c.nna < 4)
        & (c.tau_w * c.activity < -model.ZERO_THRESHOLD)
    )
    repin = ~plunging & c.grounded0 & ~c.standing & (c.accy < 0)
    relock = (
        ~ln.always
        & ~clenching
        & (c.location0 != 0)
        & (c.activity == 0)
        & (c.location0 * arc_acc > 0)
    )
    first = i32(_BIG)
    for k, fires in enumerate((lift, release, repin, relock)):
        flat = 4 * ln.lane + k
        ok = fires & ln.real & (flat >= cursor)
        first = jnp.minimum(first, jnp.min(jnp.where(ok, flat, _BIG)))
    fires = first < _BIG
    first = jnp.where(fires, first, 0)  # argmax of nothing: index 0
    return fires, first // 4, first % 4


def _trip(ln: Lanes, env: _Env, c: _Carry) -> _Carry:
    """``events._trip`` on lanes: one solve, then the bookkeeping after it."""
    lane = ln.lane
    sol = pl_lanes.solve(
        ln, c.px, c.py, c.vx, c.vy, _constraints(ln, c), c.taus, c.impact
    )
    big_l = sol.links.big_l

    # ---- ComputeAccelerations: judge the trial
    at = lane == c.joint
    a_y = jnp.sum(jnp.where(at, sol.acc[1], 0.0))
    acc_dx = tuple(
        jnp.where(ln.link, n - a, 0.0)
        for n, a in zip(sol.acc_next, sol.acc, strict=True)
    )
    arc_acc = pl_lanes.arc_rates(ln, big_l, acc_dx)
    arc_acc_j = jnp.sum(jnp.where(at, arc_acc, 0.0))
    loc_j = ln.pick_int(c.location0, c.joint)
    reject = ((c.mode == _LIFT) & (a_y < 0)) | (
        (c.mode == _RELEASE) & (arc_acc_j * loc_j > 0)
    )
    keep = ~reject
    cursor = jnp.where(reject, 4 * c.joint + c.mode, 0)
    iteration = jnp.where(keep, c.iteration + 1, c.iteration)
    over = iteration > env.cap_iterations
    c = c._replace(
        standing=jnp.where(keep, c.trial_standing, c.standing),
        activity=jnp.where(keep, c.trial_activity, c.activity),
        accx=jnp.where(keep, sol.acc[0], c.accx),
        accy=jnp.where(keep, sol.acc[1], c.accy),
        tau_w=jnp.where(keep, sol.tau_w, c.tau_w),
        fi_y=jnp.where(keep, sol.fi_y, c.fi_y),
        iteration=iteration,
        capped=c.capped | over,
    )
    # Arc accelerations of the accepted solution (the trial's, or the old).
    arc_a = lax.cond(
        keep, lambda: arc_acc, lambda: pl_lanes.arc_rates_of(ln, big_l, c.accx, c.accy)
    )
    fires, i, k = _scan_active_set(ln, c, cursor, arc_a)
    fires = fires & ~over
    ca_done = ~fires
    onehot = lane == i
    trial_standing = jnp.where(
        onehot & (k == 0), False, jnp.where(onehot & (k == 2), True, c.standing)
    )
    trial_activity = jnp.where(
        onehot & (k == 1),
        0,
        jnp.where(onehot & (k == 3), -c.location0, c.activity),
    )
    mode = jnp.minimum(k + 1, _COMMIT)  # lift, release, then commit
    nna = c.nna + (ca_done & (c.location0 != 0) & (c.activity == 0))
    nns = c.nns + (ca_done & c.grounded0 & ~c.standing)

    # ---- PrvGoAhead after the post-step solve: halve, impact or finish
    post = ca_done & (c.phase == _POST)
    top = c.sp - 1
    dt = ln.pick(c.stack, top)
    want_halve = _max_timespan(ln, sol, c.accx, c.accy, c.axx, c.axy) < dt
    fits = c.sp < jnp.minimum(env.cap_depth, events.STACK_SIZE)
    halve = post & want_halve & fits
    eps, ev_joint, ev_kind = _find_event(ln, c, sol, arc_a)
    event = post & ~halve & (eps > 0)
    finish = post & ~halve & ~event
    capped = c.capped | (post & want_halve & ~fits)
    roll = halve | event
    eps = jnp.minimum(eps, dt)
    back = jnp.where(halve, dt, eps)
    rolled = pl_lanes.step_forward(c.px, c.py, c.vx, c.vy, c.axx, c.axy, -back)
    px, py, vx, vy = (
        jnp.where(roll, b, a)
        for a, b in zip((c.px, c.py, c.vx, c.vy), rolled, strict=True)
    )
    accx = jnp.where(roll, c.axx, c.accx)
    accy = jnp.where(roll, c.axy, c.accy)
    real_time = jnp.where(roll, c.real_time - back, c.real_time)
    half = dt * 0.5
    stack_lane = lax.broadcasted_iota(jnp.int32, (_S,), 0)
    stack = jnp.where(
        stack_lane == top, jnp.where(halve, half, jnp.where(event, eps, dt)), c.stack
    )
    stack = jnp.where(
        (stack_lane == jnp.minimum(c.sp, events.STACK_SIZE - 1)) & halve, half, stack
    )
    sp = c.sp + halve.astype(jnp.int32) - finish.astype(jnp.int32)
    # Impact set-up (StopMovementDown / StopArcMovement before ImpactCore).
    ev_at = lane == ev_joint
    is_ground = ev_kind == 1
    standing = c.standing | (event & ev_at & is_ground)
    activity = jnp.where(event & ev_at & ~is_ground, 2 * ev_kind - 5, c.activity)
    plunge = jnp.where(event & is_ground, ev_joint, c.plunge)
    plunge_awx = jnp.where(event, -ln.pick(vx, ev_joint), c.plunge_awx)
    plunge_awy = jnp.where(event, -ln.pick(vy, ev_joint), c.plunge_awy)
    clench = jnp.where(event & ~is_ground, ev_joint, c.clench)

    def event_arc_rate():  # the arc velocity of the rolled-back pose
        lk, dv, _ = pl_lanes.links(ln, px, py, (vx, vy))
        return -ln.pick(pl_lanes.arc_rates(ln, lk.big_l, dv), ev_joint)

    clench_alpha = lax.cond(event, event_arc_rate, lambda: c.clench_alpha)

    # ---- after the impact solve: the velocity jumps (ImpactCore), then
    # StopMovementDown zeroes the plunging joint's velocity.
    imp = ca_done & (c.phase == _IMPACT)
    plunged = lane == c.plunge
    vx = jnp.where(imp, jnp.where(plunged, 0.0, vx + accx), vx)
    vy = jnp.where(imp, jnp.where(plunged, 0.0, vy + accy), vy)
    ax_set = (c.ax_set | ca_done) & ~imp
    plunge = jnp.where(imp, -1, plunge)
    clench = jnp.where(imp, -1, clench)

    # ---- an interval finished with the stack empty: next sub-step or the end
    sub_over = finish & (sp == 0)
    last = c.substep == model.SUBSTEP_DTS.shape[0] - 1
    done = sub_over & last
    new_sub = sub_over & ~last
    substep = c.substep + new_sub.astype(jnp.int32)

    def next_substep():
        return _substep_torques(ln, env, px, py, vx, vy, substep, c.clip_penalty)

    def same_substep():  # (the dt is unused; a branch may not return a literal)
        return c.taus, c.clip_penalty, c.clip_penalty

    taus, clip_penalty, dt_n = lax.cond(new_sub, next_substep, same_substep)
    nns = jnp.where(new_sub, 0, nns)
    nna = jnp.where(new_sub, 0, nna)
    stack = jnp.where((stack_lane == 0) & new_sub, dt_n, stack)
    sp = jnp.where(new_sub, 1, sp)

    # ---- PrvGoAhead(top): the (pre-step solve and) step
    begin = halve | (ca_done & (c.phase == _AFTER_IMPACT)) | (finish & ~done)
    need_pre = begin & ~ax_set
    do_step = (ca_done & (c.phase == _PRE)) | (begin & ax_set)
    dt_top = ln.pick(stack, sp - 1)
    stepped = pl_lanes.step_forward(px, py, vx, vy, accx, accy, dt_top)
    axx = jnp.where(do_step, accx, c.axx)
    axy = jnp.where(do_step, accy, c.axy)
    px, py, vx, vy = (
        jnp.where(do_step, b, a) for a, b in zip((px, py, vx, vy), stepped, strict=True)
    )
    real_time = jnp.where(do_step, real_time + dt_top, real_time)

    # ---- the next ComputeAccelerations, if one starts
    start = event | imp | need_pre | do_step
    # (integer arithmetic, not selects between two constants: Triton's
    # lowering mistypes those)
    phase = jnp.where(
        event,
        _IMPACT,
        jnp.where(imp, _AFTER_IMPACT, _POST - need_pre.astype(jnp.int32)),
    )
    return _Carry(
        px=px,
        py=py,
        vx=vx,
        vy=vy,
        accx=accx,
        accy=accy,
        tau_w=c.tau_w,
        fi_y=c.fi_y,
        standing=standing,
        activity=activity,
        nns=nns,
        nna=nna,
        ax_set=ax_set,
        real_time=real_time,
        trial_standing=jnp.where(start, standing, trial_standing),
        trial_activity=jnp.where(start, activity, trial_activity),
        mode=jnp.where(start, _INIT, mode),
        joint=jnp.where(start, c.joint, i),
        iteration=jnp.where(start, 0, iteration),
        impact=jnp.where(start, event, c.impact),
        grounded0=jnp.where(start, standing, c.grounded0),
        location0=jnp.where(start, -activity, c.location0),
        phase=jnp.where(start, phase, c.phase),
        axx=axx,
        axy=axy,
        stack=stack,
        sp=sp,
        plunge=plunge,
        plunge_awx=plunge_awx,
        plunge_awy=plunge_awy,
        clench=clench,
        clench_alpha=clench_alpha,
        substep=substep,
        taus=taus,
        clip_penalty=clip_penalty,
        substeps=c.substeps + begin.astype(jnp.int32),
        halvings=c.halvings + halve.astype(jnp.int32),
        events=c.events + event.astype(jnp.int32),
        capped=capped,
        done=done,
        trips=c.trips + 1,
    )


def _kernel(
    table_ref, in_f_ref, in_i_ref, out_f_ref, out_i_ref, scratch_ref, *, interpret
):
    """Step one environment: load, the trips of the control step, store."""
    env_index = pl.program_id(0)
    ln = Lanes(scratch_ref, table_ref, env_index, interpret)
    lane = ln.lane

    def row_f(name):
        return plgpu.load(in_f_ref.at[env_index, i32(_IN_F.index(name)), lane])

    def row_i(name):
        return plgpu.load(in_i_ref.at[env_index, i32(_IN_I.index(name)), lane])

    misc_f, misc_i = row_f("misc"), row_i("misc")

    def scalar(row, names, name):
        return ln.pick(row, names.index(name))

    def scalar_i(name):
        return ln.pick_int(misc_i, _MISC_IN_I.index(name))

    env = _Env(
        action=row_f("action"),
        max_taus=row_f("max_taus"),
        kp=scalar(misc_f, _MISC_IN_F, "kp"),
        kd=scalar(misc_f, _MISC_IN_F, "kd"),
        tau_penalty=scalar(misc_f, _MISC_IN_F, "tau_penalty"),
        cap_iterations=scalar_i("active_set_iterations"),
        cap_depth=scalar_i("stack_depth"),
        cap_trips=scalar_i("trips"),
    )
    px, py, vx, vy = (row_f(n) for n in ("px", "py", "vx", "vy"))
    accx, accy = row_f("ax"), row_f("ay")
    standing = row_i("standing") != 0
    activity = row_i("activity")
    ax_set = scalar_i("ax_set") != 0
    real_time = scalar(misc_f, _MISC_IN_F, "real_time")
    zeros_i = jnp.zeros((LANES,), jnp.int32)
    zero = jnp.zeros((), px.dtype)

    # Sub-step 0 up to its first solve: torques, then PrvGoAhead's step
    # (after a pre-step solve when the accelerations are not current).
    taus, penalty, dt = _substep_torques(ln, env, px, py, vx, vy, i32(0), zero)
    stepped = pl_lanes.step_forward(px, py, vx, vy, accx, accy, dt)
    stack_lane = lax.broadcasted_iota(jnp.int32, (_S,), 0)
    c = _Carry(
        *(
            jnp.where(ax_set, b, a)
            for a, b in zip((px, py, vx, vy), stepped, strict=True)
        ),
        accx=accx,
        accy=accy,
        tau_w=row_f("tau_w"),
        fi_y=jnp.zeros_like(px),
        standing=standing,
        activity=activity,
        nns=zeros_i,
        nna=zeros_i,
        ax_set=ax_set,
        real_time=jnp.where(ax_set, real_time + dt, real_time),
        trial_standing=standing,
        trial_activity=activity,
        mode=i32(_INIT),
        joint=i32(0),
        iteration=i32(0),
        impact=ax_set & False,
        grounded0=standing,
        location0=-activity,
        phase=ax_set.astype(jnp.int32),  # _POST if current, else _PRE
        axx=accx,
        axy=accy,
        stack=jnp.where(stack_lane == 0, dt, 0.0),
        sp=i32(1),
        plunge=i32(-1),
        plunge_awx=zero,
        plunge_awy=zero,
        clench=i32(-1),
        clench_alpha=zero,
        substep=i32(0),
        taus=taus,
        clip_penalty=penalty,
        substeps=i32(1),
        halvings=i32(0),
        events=i32(0),
        capped=ax_set & False,
        done=ax_set & False,
        trips=i32(0),
    )

    def cond(c):
        return ~c.done & (c.trips < env.cap_trips)

    c = lax.while_loop(cond, lambda c: _trip(ln, env, c), c)
    capped = c.capped | ~c.done

    def put_f(name, value):
        plgpu.store(out_f_ref.at[env_index, i32(_OUT_F.index(name)), lane], value)

    def put_i(name, value):
        plgpu.store(out_i_ref.at[env_index, i32(_OUT_I.index(name)), lane], value)

    for name, v in zip(
        _OUT_F[:-1], (c.px, c.py, c.vx, c.vy, c.accx, c.accy, c.tau_w), strict=True
    ):
        put_f(name, jnp.where(ln.real, v, 0.0))
    misc = jnp.where(lane == 0, c.real_time, jnp.where(lane == 1, c.clip_penalty, 0.0))
    put_f("misc", misc)
    put_i("standing", (c.standing & ln.real).astype(jnp.int32))
    put_i("activity", jnp.where(ln.real, c.activity, 0))
    misc_out = zeros_i
    for k, v in enumerate(
        (c.ax_set, c.substeps, c.halvings, c.events, capped, c.trips)
    ):
        misc_out = jnp.where(lane == k, v.astype(jnp.int32), misc_out)
    put_i("misc", misc_out)


def _pallas_step(in_f, in_i, *, num_warps: int, interpret: bool):
    """The kernel on packed ``[B, rows, 16]`` environments."""
    batch = in_f.shape[0]
    dtype = in_f.dtype
    out_shape = (
        jax.ShapeDtypeStruct((batch, len(_OUT_F), LANES), dtype),
        jax.ShapeDtypeStruct((batch, len(_OUT_I), LANES), jnp.int32),
        jax.ShapeDtypeStruct((batch, pl_lanes.SCRATCH_ROWS, LANES), dtype),
    )
    out_f, out_i, _ = pl.pallas_call(
        functools.partial(_kernel, interpret=interpret),
        out_shape=out_shape,
        grid=(batch,),
        interpret=interpret,
        compiler_params=plgpu.CompilerParams(num_warps=num_warps, num_stages=1),
        name="paper_cheetah_control_step",
    )(jnp.asarray(pl_lanes.constant_table(), dtype), in_f, in_i)
    return out_f, out_i


@functools.cache
def _batched_step(num_warps: int, interpret: bool):
    """``_pallas_step`` with a ``vmap`` rule that folds new batch axes into B."""

    @jax.custom_batching.custom_vmap
    def step(in_f, in_i):
        return _pallas_step(in_f, in_i, num_warps=num_warps, interpret=interpret)

    @step.def_vmap
    def step_batched(axis_size, in_batched, in_f, in_i):
        def full(a, batched):
            a = a if batched else jnp.broadcast_to(a, (axis_size,) + a.shape)
            return a.reshape((-1,) + a.shape[2:])

        out_f, out_i = step(full(in_f, in_batched[0]), full(in_i, in_batched[1]))
        return (
            out_f.reshape((axis_size, -1) + out_f.shape[1:]),
            out_i.reshape((axis_size, -1) + out_i.shape[1:]),
        ), (True, True)

    return step


def _lanes(values, lanes: np.ndarray, dtype) -> jax.Array:
    """``[16]`` with ``values[i]`` at lane ``lanes[i]``, exact zeros elsewhere."""
    return jnp.zeros(LANES, dtype).at[lanes].set(jnp.asarray(values, dtype))


def _misc(values, dtype) -> jax.Array:
    return (
        jnp.zeros(LANES, dtype)
        .at[: len(values)]
        .set(jnp.stack([jnp.asarray(v, dtype) for v in values]))
    )


def _pack(state: WalkerState, action, control: ControlParams, caps: events.Caps):
    """One environment's ``([10, 16] float64, [3, 16] int32)`` input rows."""
    dtype = state.pos.dtype
    joints = np.arange(N)
    rows_f = [
        _lanes(state.pos[:, 0], joints, dtype),
        _lanes(state.pos[:, 1], joints, dtype),
    ]
    rows_f += [
        _lanes(state.vel[:, 0], joints, dtype),
        _lanes(state.vel[:, 1], joints, dtype),
    ]
    rows_f += [
        _lanes(state.acc[:, 0], joints, dtype),
        _lanes(state.acc[:, 1], joints, dtype),
    ]
    rows_f += [
        _lanes(state.tau_w, joints, dtype),
        _lanes(action, model.ACTUATED, dtype),
        _lanes(control.max_taus, model.ACTUATED, dtype),
        _misc((state.real_time, control.kp, control.kd, control.tau_penalty), dtype),
    ]
    rows_i = [
        _lanes(state.is_standing, joints, jnp.int32),
        _lanes(state.arc_activity, joints, jnp.int32),
        _misc(
            (state.ax_set, caps.active_set_iterations, caps.stack_depth, caps.trips),
            jnp.int32,
        ),
    ]
    return jnp.stack(rows_f), jnp.stack(rows_i)


def _unpack(out_f, out_i) -> tuple[WalkerState, StepInfo]:
    f = {name: out_f[i] for i, name in enumerate(_OUT_F)}
    k = {name: out_i[i] for i, name in enumerate(_OUT_I)}
    misc_f = {name: f["misc"][i] for i, name in enumerate(_MISC_OUT_F)}
    misc_i = {name: k["misc"][i] for i, name in enumerate(_MISC_OUT_I)}

    def pair(x, y):
        return jnp.stack([f[x][:N], f[y][:N]], axis=-1)

    state = WalkerState(
        pos=pair("px", "py"),
        vel=pair("vx", "vy"),
        acc=pair("ax", "ay"),
        is_standing=k["standing"][:N] != 0,
        arc_activity=k["activity"][:N],
        tau_w=f["tau_w"][:N],
        ax_set=misc_i["ax_set"] != 0,
        real_time=misc_f["real_time"],
    )
    info = StepInfo(
        clip_penalty=misc_f["clip_penalty"],
        substeps=misc_i["substeps"],
        halvings=misc_i["halvings"],
        events=misc_i["events"],
        capped=misc_i["capped"] != 0,
        solves=misc_i["trips"],
    )
    return state, info


@functools.partial(jax.jit, static_argnames=("num_warps", "interpret"))
def control_step(
    state: WalkerState,
    action: jax.typing.ArrayLike,
    control: ControlParams,
    caps: events.Caps = DEFAULT_CAPS,
    *,
    num_warps: int = 1,
    interpret: bool | None = None,
) -> tuple[WalkerState, StepInfo]:
    """:func:`~acerjax.envs.paper_cheetah.walker.control_step` as one Pallas kernel.

    Same arguments and results (float64 state, the loops' caps and the
    ``capped`` flag as in the reference); ``vmap`` it for batches: all
    environments of the batch run in one launch, each through its own trips.
    No derivative rule (the physics is event-driven).

    Args:
      state: the walker (float64: needs ``jax_enable_x64``).
      action: ``[6]`` added to the PD term of joints 1, 2, 3, 6, 7, 8.
      control: the control law's parameters (may differ per environment).
      caps: the loops' bounds (may differ per environment).
      num_warps: warps per program (Triton).
      interpret: Pallas interpret mode; default: off a GPU.

    Returns:
      The state after the 10 sub-steps, and :class:`StepInfo`.
    """
    if interpret is None:
        interpret = jax.default_backend() != "gpu"
    in_f, in_i = _pack(state, jnp.asarray(action, state.pos.dtype), control, caps)
    out_f, out_i = _batched_step(num_warps, interpret)(in_f[None], in_i[None])
    return _unpack(out_f[0], out_i[0])
