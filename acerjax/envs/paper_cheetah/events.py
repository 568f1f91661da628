"""The event-driven integrator of dotRL's walker (Manipulators.cs A2DWalker).

One control step runs 10 sub-steps; each is ``GoAhead(taus, dt)``, whose
recursion ``PrvGoAhead`` (Manipulators.cs:867-985) steps the chain with
constant accelerations, then

- halves the step (rolls back, runs two half steps) when the accelerations
  changed too much or a link turns too fast (``GetMaxTimespan < dt``);
- on a ground contact or an arc-limit crossing, rolls back to the crossing
  (``GetTimeAfterImpact``), applies an inelastic impulse through the chain
  (``StopMovementDown`` / ``StopArcMovement`` → ``ImpactCore``) and steps the
  remaining time again.

After every step and impulse, ``ComputeAccelerations`` (Manipulators.cs:670-789)
re-solves the chain in an active-set loop: pinned joints are released when the
ground pulls them, joints at a limit when the limit pulls them, and re-pinned
or re-locked when that was wrong (at most 30 iterations, as in C#).

The recursion becomes one ``lax.while_loop`` over an explicit stack of pending
sub-step lengths (pop; halve: push dt/2 twice; event: replace by ε), which
visits the sub-intervals in the C# depth-first order. The active-set loop is
folded into the same loop: every trip does exactly one chain solve (the next
trial of the active-set loop, see :func:`_scan_active_set`), followed by the
bookkeeping that needs no solve (stepping, rolling back, event detection, the
next sub-step's control torques). Under ``vmap`` each trip costs one solve per
lane, and the loop runs until the slowest lane is done.

A rejected active-set trial in C# is undone by re-solving with the old flags;
the solve is a pure function of the state and flags, so here the old solution
is kept instead (same numbers, one solve fewer).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from acerjax.envs.paper_cheetah import chain, control, geometry, model

N = model.N_JOINTS


# Size of the pending-interval stack (static); Caps.stack_depth may lower it.
STACK_SIZE = 48


class Caps(NamedTuple):
    """Loop bounds; reaching one sets ``StepInfo.capped``.

    A pytree of int leaves, so a lower cap (the tests use some) reuses the
    compiled step instead of recompiling.

    Attributes:
      active_set_iterations: ComputeAccelerations' iterations; C# throws
        ("Shuffling") past 30 (Manipulators.cs:678). Here that call stops and
        keeps its current flags.
      stack_depth: pending sub-intervals, the halving depth + 1, at most
        :data:`STACK_SIZE`. C#'s ``Contract.Requires(goAheadLevel <= 40)`` is
        compiled out; the recorded runs reach depth 14. A halving that does not
        fit is skipped (the interval is taken whole).
      trips: solves per control step, a last resort against a loop that never
        ends (the recorded steps need at most a few hundred); when reached the
        step stops where it is.
    """

    active_set_iterations: int | jax.Array = 30
    stack_depth: int | jax.Array = STACK_SIZE
    trips: int | jax.Array = 20000


def validate_caps(caps: Caps) -> None:
    """Raises ValueError naming the field if a (concrete) cap is out of range."""
    for name, value in caps._asdict().items():
        if int(value) < 1:
            raise ValueError(f"Caps.{name} must be >= 1, got {value}")
    if int(caps.stack_depth) > STACK_SIZE:
        raise ValueError(f"Caps.stack_depth must be <= {STACK_SIZE}")


# Active-set trial modes.
_INIT, _LIFT, _RELEASE, _COMMIT = 0, 1, 2, 3
# What the finished ComputeAccelerations was for.
_PRE, _POST, _IMPACT, _AFTER_IMPACT = 0, 1, 2, 3


class _Carry(NamedTuple):
    # walker (the C# object's fields)
    pos: jax.Array  # [10, 2]
    vel: jax.Array  # [10, 2]
    acc: jax.Array  # [10, 2] accepted solution
    tau_w: jax.Array  # [10] accepted solution
    fi_y: jax.Array  # [10] accepted solution: vertical non-ground force
    standing: jax.Array  # [10] bool
    activity: jax.Array  # [10] int32
    nns: jax.Array  # [10] int32 NoNotStanding
    nna: jax.Array  # [10] int32 NoNotActive
    ax_set: jax.Array  # () bool
    real_time: jax.Array  # ()
    # ComputeAccelerations
    trial_standing: jax.Array  # [10] flags of the next solve
    trial_activity: jax.Array  # [10]
    mode: jax.Array  # () int32 trial mode
    joint: jax.Array  # () int32 joint of the trial
    iteration: jax.Array  # () int32 C# `iteration`
    impact: jax.Array  # () bool impact solve
    grounded0: jax.Array  # [10] bool IsGrounded, fixed within one call
    location0: jax.Array  # [10] int32 ArcLocation, fixed within one call
    phase: jax.Array  # () int32 what the call is for
    # PrvGoAhead
    ax: jax.Array  # [10, 2] SaveAx()
    stack: jax.Array  # [S] pending dt's; top at sp - 1
    sp: jax.Array  # () int32
    plunge: jax.Array  # () int32 joint in a ground impact, -1 none
    plunge_aw: jax.Array  # [2]
    clench: jax.Array  # () int32 joint in an arc impact, -1 none
    clench_alpha: jax.Array  # ()
    # control step
    substep: jax.Array  # () int32
    action: jax.Array  # [6]
    taus: jax.Array  # [10]
    clip_penalty: jax.Array  # ()
    substeps: jax.Array  # () int32
    halvings: jax.Array  # () int32
    events: jax.Array  # () int32
    capped: jax.Array  # () bool
    done: jax.Array  # () bool
    trips: jax.Array  # () int32


def constraints(c: _Carry) -> chain.Constraints:
    """The chain's constraints for the trial flags (led = standing, etc.)."""
    idx = jnp.arange(N)
    dtype = c.pos.dtype
    plunging = idx == c.plunge
    clenching = idx == c.clench
    always = jnp.asarray(model.ALWAYS_STIFF)
    limit_arc = jnp.where(
        c.trial_activity == 1,
        jnp.asarray(np.nan_to_num(model.MIN_ARCS), dtype),
        jnp.asarray(np.nan_to_num(model.MAX_ARCS), dtype),
    )
    return chain.Constraints(
        led=c.trial_standing,
        lead_acc=jnp.where(plunging[:, None], c.plunge_aw[None, :], 0.0).astype(dtype),
        stiff=always | ((c.trial_activity != 0) & ~clenching),
        arc_w=jnp.where(
            always,
            jnp.asarray(np.nan_to_num(model.ALWAYS_STIFF_ARC_W), dtype),
            limit_arc,
        ),
        const_acc=clenching,
        alpha_w=jnp.where(clenching, c.clench_alpha, 0.0).astype(dtype),
    )


def _scan_active_set(c: _Carry, cursor: jax.Array):
    """The first check of ComputeAccelerations' ``for i`` loop that fires.

    Checks (i, k) in the C# order from flat index ``cursor = 4 i + k`` on, on
    the accepted solution: k = 0 lift-off, 1 limit release, 2 re-pin,
    3 re-lock (Manipulators.cs:686-769). Returns (fires, i, k).
    """
    idx = jnp.arange(N)
    plunging = idx == c.plunge
    clenching = idx == c.clench
    always = jnp.asarray(model.ALWAYS_STIFF)
    early = c.iteration < N
    arc_acc = geometry.joint_arc_accelerations(c.pos, c.acc)
    lift = (
        ~plunging & c.standing & early & (c.nns < 4) & (c.fi_y > model.ZERO_THRESHOLD)
    )
    release = (
        ~always
        & ~clenching
        & (c.activity != 0)
        & early
        & (c.nna < 4)
        & (c.tau_w * c.activity < -model.ZERO_THRESHOLD)
    )
    repin = ~plunging & c.grounded0 & ~c.standing & (c.acc[:, 1] < 0)
    relock = (
        ~always
        & ~clenching
        & (c.location0 != 0)
        & (c.activity == 0)
        & (c.location0 * arc_acc > 0)
    )
    fires = jnp.stack([lift, release, repin, relock], axis=1).reshape(-1)
    fires = fires & (jnp.arange(4 * N) >= cursor)
    first = jnp.argmax(fires)
    return jnp.any(fires), first // 4, first % 4


def _fi_y(sol: chain.Solution) -> jax.Array:
    # Manipulators.cs:691-695: Fi = Fe + Fd - Fd_next (the force the ground holds).
    fd_next = jnp.concatenate([sol.fd[1:, 1], jnp.zeros(1, sol.fd.dtype)])
    return (sol.fe[:, 1] + sol.fd[:, 1]) - fd_next


def _step_forward(pos, vel, acc, dt):
    # A2D.AStepForward: x += v dt + 0.5 a dt dt; v += a dt (C# operand order).
    pos = pos + (vel * dt + ((0.5 * acc) * dt) * dt)
    vel = vel + acc * dt
    return pos, vel


def _max_timespan(pos, vel, acc, ax):
    # GetMaxTimespan (Manipulators.cs:650-665).
    _, big_l = geometry.links(pos)
    dv = vel[1:] - vel[:-1]
    arc_v = jnp.abs(dv[:, 0] * big_l[:, 0] + dv[:, 1] * big_l[:, 1])
    max_arc_v = jnp.maximum(1e-20, jnp.max(arc_v))
    da = acc - ax
    max_da = jnp.maximum(
        1e-20, jnp.max(jnp.sqrt(da[:, 0] * da[:, 0] + da[:, 1] * da[:, 1]))
    )
    return jnp.minimum(
        model.AX_MAX_DELTA_V / max_da, model.MAX_LINK_ARC_PER_STEP / max_arc_v
    )


def time_after_impact(y, v, a):
    """GetTimeAfterImpact: how long ago ``y`` crossed 0 moving at ``v``, ``a``.

    -1 when ``y >= 0`` or ``v >= 0`` (Manipulators.cs:830-854).
    """
    delta = jnp.maximum(v * v - (a * y) * 2, 0.0)
    safe_a = jnp.where(a != 0, a, 1.0)
    eps = jnp.where(
        a != 0, (v + jnp.sqrt(delta)) / safe_a, y / jnp.where(v != 0, v, -1.0)
    )
    return jnp.where((y >= 0) | (v >= 0), -1.0, eps)


def _find_event(c: _Carry):
    """PrvGoAhead's event search (Manipulators.cs:897-943): (ε, joint, kind).

    kind 1 ground contact, 2 upper arc limit, 3 lower arc limit; ε > 0 iff one
    happened. Ties go to the first (joint-major, then kind) as in C#.
    """
    dtype = c.pos.dtype
    always = jnp.asarray(model.ALWAYS_STIFF)
    arc = geometry.joint_arcs(c.pos)
    arc_v = geometry.joint_arc_velocities(c.pos, c.vel)
    arc_a = geometry.joint_arc_accelerations(c.pos, c.acc)
    lo = jnp.asarray(model.MIN_ARCS, dtype)
    hi = jnp.asarray(model.MAX_ARCS, dtype)
    free = ~always & (c.activity == 0)
    y, vy, ay = c.pos[:, 1], c.vel[:, 1], c.acc[:, 1]
    ground = ~c.standing & (y < 0) & (vy < 0)
    upper = free & (arc > hi) & (arc_v > 0)
    lower = free & (arc < lo) & (arc_v < 0)
    eps = jnp.stack(
        [
            jnp.where(ground, time_after_impact(y, vy, ay), -jnp.inf),
            jnp.where(upper, time_after_impact(hi - arc, -arc_v, -arc_a), -jnp.inf),
            jnp.where(lower, time_after_impact(arc - lo, arc_v, arc_a), -jnp.inf),
        ],
        axis=1,
    ).reshape(-1)
    eps = jnp.where(jnp.isnan(eps), -jnp.inf, eps)
    best = jnp.argmax(eps)
    return eps[best], best // 3, best % 3 + 1


def _substep_torques(c: _Carry, params) -> tuple[jax.Array, jax.Array, jax.Array]:
    """PerformAction's loop body before GoAhead: torques, penalty, dt."""
    dt = jnp.asarray(model.SUBSTEP_DTS, c.pos.dtype)[c.substep]
    taus, excess = control.torques(c.pos, c.vel, c.action, params)
    penalty = c.clip_penalty
    for i in range(6):  # reward -= |t - u| tau_penalty dt / ext, joint by joint
        penalty = penalty - excess[i] * params.tau_penalty * dt / model.EXTERNAL_DT
    return taus, penalty, dt


def _masked(mask, new, old):
    return jnp.where(mask, new, old)


def _trip(c: _Carry, params, caps: Caps) -> _Carry:
    """One solve of the active-set loop, then whatever follows without a solve.

    The bookkeeping is a fixed sequence of masked stages (which one applies
    depends on what the finished ComputeAccelerations was for), so each field
    is touched a few times and nothing is computed twice.
    """
    idx = jnp.arange(N)
    sol = chain.solve(c.pos, c.vel, constraints(c), c.taus, c.impact)

    # ---- ComputeAccelerations: judge the trial
    at = idx == c.joint
    a_y = jnp.sum(jnp.where(at, sol.acc[:, 1], 0.0))
    arc_acc = geometry.joint_arc_accelerations(c.pos, sol.acc)
    arc_acc_j = jnp.sum(jnp.where(at, arc_acc, 0.0))
    loc_j = jnp.sum(jnp.where(at, c.location0, 0))
    reject = ((c.mode == _LIFT) & (a_y < 0)) | (
        (c.mode == _RELEASE) & (arc_acc_j * loc_j > 0)
    )
    keep = ~reject
    standing = _masked(keep, c.trial_standing, c.standing)
    activity = _masked(keep, c.trial_activity, c.activity)
    acc = _masked(keep, sol.acc, c.acc)
    tau_w = _masked(keep, sol.tau_w, c.tau_w)
    fi_y = _masked(keep, _fi_y(sol), c.fi_y)
    # A rejected trial goes on with the next check of the same joint; anything
    # else starts a new C# iteration (`once_again`) from joint 0.
    cursor = jnp.where(reject, 4 * c.joint + c.mode, 0)
    iteration = jnp.where(keep, c.iteration + 1, c.iteration)
    over = iteration > caps.active_set_iterations
    c = c._replace(
        standing=standing,
        activity=activity,
        acc=acc,
        tau_w=tau_w,
        fi_y=fi_y,
        iteration=iteration,
        capped=c.capped | over,
    )
    fires, i, k = _scan_active_set(c, cursor)
    fires = fires & ~over
    ca_done = ~fires
    onehot = idx == i
    trial_standing = jnp.where(
        onehot & (k == 0), False, jnp.where(onehot & (k == 2), True, c.standing)
    )
    trial_activity = jnp.where(
        onehot & (k == 1), 0, jnp.where(onehot & (k == 3), -c.location0, c.activity)
    )
    mode = jnp.where(k == 0, _LIFT, jnp.where(k == 1, _RELEASE, _COMMIT))
    # Epilogue (Manipulators.cs:773-788).
    nna = c.nna + (ca_done & (c.location0 != 0) & (c.activity == 0))
    nns = c.nns + (ca_done & c.grounded0 & ~c.standing)

    # ---- PrvGoAhead after the post-step solve: halve, impact or finish
    post = ca_done & (c.phase == _POST)
    top = c.sp - 1
    dt = c.stack[top]
    want_halve = _max_timespan(c.pos, c.vel, c.acc, c.ax) < dt
    fits = c.sp < jnp.minimum(caps.stack_depth, STACK_SIZE)
    halve = post & want_halve & fits
    eps, ev_joint, ev_kind = _find_event(c)
    event = post & ~halve & (eps > 0)
    finish = post & ~halve & ~event
    capped = c.capped | (post & want_halve & ~fits)
    # Roll back to the start of the interval (halve) or to the crossing (event).
    roll = halve | event
    eps = jnp.minimum(eps, dt)
    back = jnp.where(halve, dt, eps)
    pos_b, vel_b = _step_forward(c.pos, c.vel, c.ax, -back)
    pos = _masked(roll, pos_b, c.pos)
    vel = _masked(roll, vel_b, c.vel)
    acc = _masked(roll, c.ax, c.acc)
    real_time = _masked(roll, c.real_time - back, c.real_time)
    # Stack: halve → [.., dt/2, dt/2]; event → [.., ε] (the tail call); finish → pop.
    half = dt * 0.5
    stack = c.stack.at[top].set(jnp.where(halve, half, jnp.where(event, eps, dt)))
    stack = stack.at[jnp.minimum(c.sp, STACK_SIZE - 1)].set(
        jnp.where(halve, half, stack[jnp.minimum(c.sp, STACK_SIZE - 1)])
    )
    sp = c.sp + halve - finish
    # Impact set-up (StopMovementDown / StopArcMovement before ImpactCore).
    ev_at = idx == ev_joint
    is_ground = ev_kind == 1
    arc_v = geometry.joint_arc_velocities(pos, vel)
    standing = c.standing | (event & ev_at & is_ground)
    activity = jnp.where(
        event & ev_at & ~is_ground, jnp.where(ev_kind == 2, -1, 1), c.activity
    )
    plunge = jnp.where(event & is_ground, ev_joint, c.plunge)
    plunge_aw = _masked(event, -vel[ev_joint], c.plunge_aw)
    clench = jnp.where(event & ~is_ground, ev_joint, c.clench)
    clench_alpha = _masked(event, -arc_v[ev_joint], c.clench_alpha)

    # ---- after the impact solve: the velocity jumps (ImpactCore), then
    # StopMovementDown zeroes the plunging joint's velocity.
    imp = ca_done & (c.phase == _IMPACT)
    vel_i = jnp.where((idx == c.plunge)[:, None], 0.0, vel + acc)
    vel = _masked(imp, vel_i, vel)
    ax_set = (c.ax_set | ca_done) & ~imp
    plunge = jnp.where(imp, -1, plunge)
    clench = jnp.where(imp, -1, clench)

    # ---- an interval finished with the stack empty: next sub-step or the end
    sub_over = finish & (sp == 0)
    last = c.substep == model.SUBSTEP_DTS.shape[0] - 1
    done = sub_over & last
    new_sub = sub_over & ~last
    substep = c.substep + new_sub
    c = c._replace(
        pos=pos,
        vel=vel,
        acc=acc,
        real_time=real_time,
        standing=standing,
        activity=activity,
        substep=substep,
    )
    taus_n, penalty_n, dt_n = _substep_torques(c, params)
    taus = _masked(new_sub, taus_n, c.taus)
    clip_penalty = _masked(new_sub, penalty_n, c.clip_penalty)
    nns = jnp.where(new_sub, 0, nns)
    nna = jnp.where(new_sub, 0, nna)
    stack = stack.at[0].set(jnp.where(new_sub, dt_n, stack[0]))
    sp = jnp.where(new_sub, 1, sp)

    # ---- PrvGoAhead(top): the (pre-step solve and) step
    begin = halve | (ca_done & (c.phase == _AFTER_IMPACT)) | (finish & ~done)
    need_pre = begin & ~ax_set
    do_step = (ca_done & (c.phase == _PRE)) | (begin & ax_set)
    dt_top = stack[sp - 1]
    pos_s, vel_s = _step_forward(pos, vel, acc, dt_top)
    ax = _masked(do_step, acc, c.ax)
    pos = _masked(do_step, pos_s, pos)
    vel = _masked(do_step, vel_s, vel)
    real_time = _masked(do_step, real_time + dt_top, real_time)

    # ---- the next ComputeAccelerations, if one starts
    start = event | imp | need_pre | do_step
    phase = jnp.where(
        event,
        _IMPACT,
        jnp.where(imp, _AFTER_IMPACT, jnp.where(need_pre, _PRE, _POST)),
    )
    return c._replace(
        pos=pos,
        vel=vel,
        acc=acc,
        real_time=real_time,
        nns=nns,
        nna=nna,
        ax_set=ax_set,
        trial_standing=jnp.where(start, standing, trial_standing),
        trial_activity=jnp.where(start, activity, trial_activity).astype(jnp.int32),
        mode=jnp.where(start, _INIT, mode).astype(jnp.int32),
        joint=jnp.where(start, c.joint, i).astype(jnp.int32),
        iteration=jnp.where(start, 0, iteration).astype(jnp.int32),
        impact=jnp.where(start, event, c.impact),
        grounded0=jnp.where(start, standing, c.grounded0),
        location0=jnp.where(start, -activity, c.location0).astype(jnp.int32),
        phase=jnp.where(start, phase, c.phase).astype(jnp.int32),
        ax=ax,
        stack=stack,
        sp=sp.astype(jnp.int32),
        plunge=plunge.astype(jnp.int32),
        plunge_aw=plunge_aw,
        clench=clench.astype(jnp.int32),
        clench_alpha=clench_alpha,
        taus=taus,
        clip_penalty=clip_penalty,
        substeps=c.substeps + begin,
        halvings=c.halvings + halve,
        events=c.events + event,
        capped=capped,
        done=done,
        trips=c.trips + 1,
    )


def run_control_step(state, action, params, caps: Caps) -> _Carry:
    """The whole control step as one while loop; returns the final carry.

    ``state`` is a :class:`~acerjax.envs.paper_cheetah.walker.WalkerState`
    (not imported: walker imports this module).
    """
    pos, vel, acc, tau_w = state.pos, state.vel, state.acc, state.tau_w
    dtype = pos.dtype
    zeros_i = jnp.zeros(N, jnp.int32)
    standing = state.is_standing
    activity = state.arc_activity.astype(jnp.int32)
    ax_set = jnp.asarray(state.ax_set)
    real_time = state.real_time
    c = _Carry(
        pos=pos,
        vel=vel,
        acc=acc,
        tau_w=tau_w,
        fi_y=jnp.zeros(N, dtype),
        standing=standing,
        activity=activity,
        nns=zeros_i,
        nna=zeros_i,
        ax_set=ax_set,
        real_time=jnp.asarray(real_time, dtype),
        trial_standing=standing,
        trial_activity=activity,
        mode=jnp.int32(_INIT),
        joint=jnp.int32(0),
        iteration=jnp.int32(0),
        impact=jnp.asarray(False),
        grounded0=standing,
        location0=-activity,
        phase=jnp.where(ax_set, _POST, _PRE).astype(jnp.int32),
        ax=acc,
        stack=jnp.zeros(STACK_SIZE, dtype),
        sp=jnp.int32(1),
        plunge=jnp.int32(-1),
        plunge_aw=jnp.zeros(2, dtype),
        clench=jnp.int32(-1),
        clench_alpha=jnp.zeros((), dtype),
        substep=jnp.int32(0),
        action=jnp.asarray(action, dtype),
        taus=jnp.zeros(N, dtype),
        clip_penalty=jnp.zeros((), dtype),
        substeps=jnp.int32(1),
        halvings=jnp.int32(0),
        events=jnp.int32(0),
        capped=jnp.asarray(False),
        done=jnp.asarray(False),
        trips=jnp.int32(0),
    )
    # Sub-step 0 up to its first solve: torques, then PrvGoAhead's step
    # (after a pre-step solve when the accelerations are not current).
    taus, penalty, dt = _substep_torques(c, params)
    pos_s, vel_s = _step_forward(pos, vel, acc, dt)
    c = c._replace(
        taus=taus,
        clip_penalty=penalty,
        stack=c.stack.at[0].set(dt),
        pos=_masked(ax_set, pos_s, pos),
        vel=_masked(ax_set, vel_s, vel),
        real_time=_masked(ax_set, c.real_time + dt, c.real_time),
    )

    def cond(c):
        return ~c.done & (c.trips < caps.trips)

    c = jax.lax.while_loop(cond, lambda c: _trip(c, params, caps), c)
    return c._replace(capped=c.capped | ~c.done)
