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

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from acerjax.envs.paper_cheetah import chain, model

N = model.N_JOINTS


@dataclasses.dataclass(frozen=True)
class Caps:
    """Loop bounds (static). Reaching one sets ``StepInfo.capped``.

    Attributes:
      active_set_iterations: ComputeAccelerations' iterations; C# throws
        ("Shuffling") past 30 (Manipulators.cs:678). Here the loop stops and the
        current flags are kept.
      stack_depth: pending sub-intervals, i.e. the halving depth + 1; C#'s
        ``Contract.Requires(goAheadLevel <= 40)`` is compiled out, the recorded
        runs reach depth 14. A halving that does not fit is skipped (the step is
        taken whole).
      trips: solves per control step, a last resort against a loop that never
        ends; the recorded runs need at most a few hundred. When reached the
        step stops where it is.
    """

    active_set_iterations: int = 30
    stack_depth: int = 48
    trips: int = 20000

    def __post_init__(self):
        for f in dataclasses.fields(self):
            if int(getattr(self, f.name)) < 1:
                raise ValueError(f"Caps.{f.name} must be >= 1")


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


def _where(c, a, b):
    return jax.tree.map(lambda x, y: jnp.where(c, x, y), a, b)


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


def _scan_active_set(c: _Carry, cursor: jax.Array, caps: Caps):
    """The first check of ComputeAccelerations' ``for i`` loop that fires.

    Checks (i, k) in the C# order from flat index ``cursor = 4 i + k`` on, on
    the accepted solution: k = 0 lift-off, 1 limit release, 2 re-pin,
    3 re-lock (Manipulators.cs:686-769). Returns (fires, i, k).
    """
    del caps
    idx = jnp.arange(N)
    plunging = idx == c.plunge
    clenching = idx == c.clench
    always = jnp.asarray(model.ALWAYS_STIFF)
    early = c.iteration < N
    arc_acc = chain.joint_arc_accelerations(c.pos, c.acc)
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


def _start_ca(c: _Carry, impact, phase) -> _Carry:
    return c._replace(
        trial_standing=c.standing,
        trial_activity=c.activity,
        mode=jnp.int32(_INIT),
        iteration=jnp.int32(0),
        impact=jnp.asarray(impact),
        grounded0=c.standing,
        location0=-c.activity,
        phase=jnp.int32(phase),
    )


def _step_forward(pos, vel, acc, dt):
    # A2D.AStepForward: x += v dt + 0.5 a dt dt; v += a dt (C# operand order).
    pos = pos + (vel * dt + ((0.5 * acc) * dt) * dt)
    vel = vel + acc * dt
    return pos, vel


def _max_timespan(pos, vel, acc, ax):
    # GetMaxTimespan (Manipulators.cs:650-665).
    _, big_l = chain.links(pos)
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
    arc = chain.joint_arcs(c.pos)
    arc_v = chain.joint_arc_velocities(c.pos, c.vel)
    arc_a = chain.joint_arc_accelerations(c.pos, c.acc)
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


def control_torques(pos, vel, action, control):
    """StabilizedPD torques of one sub-step (HalfCheetah.cs:129-159).

    Returns:
      taus: ``[10]`` joint torques (0 except at p = 1, 2, 3, 6, 7, 8).
      excess: ``[6]`` ``|clip(u) - u|`` per actuated joint.
    """
    dtype = pos.dtype
    r, _ = chain.links(pos)
    ref = jnp.broadcast_to(jnp.asarray([1.0, 0.0], dtype), r.shape)
    arcs = chain.angle_to(ref, r)  # GetLinkArcs
    dv = vel[1:] - vel[:-1]
    ll = jnp.asarray(model.LINK_LENGTHS, dtype)
    d_arcs = (-r[:, 1] * dv[:, 0] + r[:, 0] * dv[:, 1]) / ll  # GetLinkArcVelocities
    p = model.ACTUATED
    arc = arcs[p] - arcs[p - 1]
    arc = chain.standardized_arc(arc - jnp.asarray(model.NOMINAL_ARCS[p - 1], dtype))
    d_arc = d_arcs[p] - d_arcs[p - 1]
    pd = jnp.arctan(-arc * control.kp - d_arc * control.kd) * 2 / model.PI
    u = pd + action
    clipped = jnp.clip(u, -1.0, 1.0)
    taus = jnp.zeros(N, dtype).at[p].set(clipped * control.max_taus)
    return taus, jnp.abs(clipped - u)


def _begin_substep(c: _Carry, control, caps: Caps) -> _Carry:
    """PerformAction's loop body up to GoAhead: torques, penalty, reset counters."""
    dt = jnp.asarray(model.SUBSTEP_DTS, c.pos.dtype)[c.substep]
    taus, excess = control_torques(c.pos, c.vel, c.action, control)
    penalty = c.clip_penalty
    for i in range(6):  # reward -= |t - u| tau_penalty dt / ext, joint by joint
        penalty = penalty - excess[i] * control.tau_penalty * dt / model.EXTERNAL_DT
    zeros = jnp.zeros(N, jnp.int32)
    stack = c.stack.at[0].set(dt)
    return c._replace(
        taus=taus,
        clip_penalty=penalty,
        nns=zeros,
        nna=zeros,
        stack=stack,
        sp=jnp.int32(1),
    )


def _begin_go_ahead(c: _Carry) -> _Carry:
    """PrvGoAhead(top of stack) up to the post-step ComputeAccelerations."""
    c = c._replace(substeps=c.substeps + 1)
    pre = _start_ca(c, False, _PRE)
    return _where(~c.ax_set, pre, _do_step(c))


def _do_step(c: _Carry) -> _Carry:
    dt = c.stack[c.sp - 1]
    pos, vel = _step_forward(c.pos, c.vel, c.acc, dt)
    c = c._replace(ax=c.acc, pos=pos, vel=vel, real_time=c.real_time + dt)
    return _start_ca(c, False, _POST)


def _after_ca(c: _Carry, control, caps: Caps) -> _Carry:
    """What PrvGoAhead does once a ComputeAccelerations has finished."""
    dtype = c.pos.dtype
    # -- after the pre-step solve: step
    from_pre = _do_step(c)

    # -- after the post-step solve: halve, impact, or finish this interval
    dt = c.stack[c.sp - 1]
    halve = _max_timespan(c.pos, c.vel, c.acc, c.ax) < dt
    fits = c.sp < caps.stack_depth
    eps, ev_joint, ev_kind = _find_event(c)
    event = ~(halve & fits) & (eps > 0)
    back = jnp.where(halve & fits, dt, jnp.minimum(eps, dt))
    pos_b, vel_b = _step_forward(c.pos, c.vel, c.ax, -back)
    rolled = c._replace(acc=c.ax, pos=pos_b, vel=vel_b, real_time=c.real_time - back)

    half = dt * 0.5
    halved = rolled._replace(
        stack=rolled.stack.at[c.sp - 1].set(half).at[c.sp].set(half),
        sp=c.sp + 1,
        halvings=c.halvings + 1,
    )
    halved = _begin_go_ahead(halved)

    # Impact set-up (StopMovementDown / StopArcMovement before ImpactCore).
    arc_v = chain.joint_arc_velocities(rolled.pos, rolled.vel)
    is_ground = ev_kind == 1
    onehot = jnp.arange(N) == ev_joint
    impacting = rolled._replace(
        standing=rolled.standing | (onehot & is_ground),
        activity=jnp.where(
            onehot & ~is_ground, jnp.where(ev_kind == 2, -1, 1), rolled.activity
        ).astype(jnp.int32),
        plunge=jnp.where(is_ground, ev_joint, -1).astype(jnp.int32),
        plunge_aw=-rolled.vel[ev_joint],
        clench=jnp.where(is_ground, -1, ev_joint).astype(jnp.int32),
        clench_alpha=-arc_v[ev_joint],
        stack=rolled.stack.at[c.sp - 1].set(jnp.minimum(eps, dt)),
        events=c.events + 1,
    )
    impacting = _start_ca(impacting, True, _IMPACT)

    # Interval finished: pop; next interval, next sub-step, or the end.
    popped = c._replace(sp=c.sp - 1)
    substep_over = popped.sp == 0
    last = c.substep == model.SUBSTEP_DTS.shape[0] - 1
    next_sub = _begin_substep(popped._replace(substep=c.substep + 1), control, caps)
    nxt = _where(substep_over, next_sub, popped)
    nxt = _begin_go_ahead(nxt)
    finished = _where(substep_over & last, popped._replace(done=jnp.asarray(True)), nxt)

    from_post = _where(halve & fits, halved, _where(event, impacting, finished))
    from_post = from_post._replace(capped=from_post.capped | (halve & ~fits))

    # -- after the impact solve: apply the velocity jumps (ImpactCore, then
    # StopMovementDown zeroes the plunging joint's velocity).
    vel_i = c.vel + c.acc
    vel_i = jnp.where((jnp.arange(N) == c.plunge)[:, None], jnp.zeros((), dtype), vel_i)
    from_impact = c._replace(
        vel=vel_i, ax_set=jnp.asarray(False), plunge=jnp.int32(-1), clench=jnp.int32(-1)
    )
    from_impact = _start_ca(from_impact, False, _AFTER_IMPACT)

    # -- after the post-impact solve: PrvGoAhead(ε) (its ax_set is true)
    from_after = _begin_go_ahead(c)

    out = _where(c.phase == _PRE, from_pre, from_post)
    out = _where(c.phase == _IMPACT, from_impact, out)
    return _where(c.phase == _AFTER_IMPACT, from_after, out)


def _trip(c: _Carry, control, caps: Caps) -> _Carry:
    """One solve of the active-set loop, then whatever follows without a solve."""
    sol = chain.solve(c.pos, c.vel, constraints(c), c.taus, c.impact)
    arc_acc = chain.joint_arc_accelerations(c.pos, sol.acc)
    at = jnp.arange(N) == c.joint
    a_y = jnp.sum(jnp.where(at, sol.acc[:, 1], 0.0))
    arc_acc_j = jnp.sum(jnp.where(at, arc_acc, 0.0))
    loc_j = jnp.sum(jnp.where(at, c.location0, 0))
    reject = ((c.mode == _LIFT) & (a_y < 0)) | (
        (c.mode == _RELEASE) & (arc_acc_j * loc_j > 0)
    )
    accepted = c._replace(
        standing=c.trial_standing,
        activity=c.trial_activity,
        acc=sol.acc,
        tau_w=sol.tau_w,
        fi_y=_fi_y(sol),
    )
    c = _where(reject, c, accepted)
    # A rejected trial goes on with the next check of the same joint; anything
    # else starts a new C# iteration (`once_again`) from joint 0.
    new_iteration = ~reject
    cursor = jnp.where(reject, 4 * c.joint + c.mode, 0)
    iteration = jnp.where(new_iteration, c.iteration + 1, c.iteration)
    over = iteration > caps.active_set_iterations
    c = c._replace(iteration=iteration, capped=c.capped | over)
    fires, i, k = _scan_active_set(c, cursor, caps)
    fires = fires & ~over
    onehot = jnp.arange(N) == i
    trial_standing = jnp.where(
        onehot & (k == 0), False, jnp.where(onehot & (k == 2), True, c.standing)
    )
    trial_activity = jnp.where(
        onehot & (k == 1), 0, jnp.where(onehot & (k == 3), -c.location0, c.activity)
    ).astype(jnp.int32)
    mode = jnp.where(k == 0, _LIFT, jnp.where(k == 1, _RELEASE, _COMMIT))
    next_trial = c._replace(
        trial_standing=trial_standing,
        trial_activity=trial_activity,
        mode=mode.astype(jnp.int32),
        joint=i.astype(jnp.int32),
    )
    # ComputeAccelerations' epilogue (Manipulators.cs:773-788).
    finished = c._replace(
        nna=c.nna + ((c.location0 != 0) & (c.activity == 0)),
        nns=c.nns + (c.grounded0 & ~c.standing),
        ax_set=jnp.asarray(True),
    )
    finished = _after_ca(finished, control, caps)
    c = _where(fires, next_trial, finished)
    return c._replace(trips=c.trips + 1)


def run_control_step(
    pos,
    vel,
    acc,
    standing,
    activity,
    tau_w,
    ax_set,
    real_time,
    action,
    control,
    caps: Caps,
):
    """The whole control step as one while loop; returns the final carry."""
    dtype = pos.dtype
    zeros_i = jnp.zeros(N, jnp.int32)
    c = _Carry(
        pos=pos,
        vel=vel,
        acc=acc,
        tau_w=tau_w,
        fi_y=jnp.zeros(N, dtype),
        standing=standing,
        activity=activity.astype(jnp.int32),
        nns=zeros_i,
        nna=zeros_i,
        ax_set=jnp.asarray(ax_set),
        real_time=jnp.asarray(real_time, dtype),
        trial_standing=standing,
        trial_activity=activity.astype(jnp.int32),
        mode=jnp.int32(_INIT),
        joint=jnp.int32(0),
        iteration=jnp.int32(0),
        impact=jnp.asarray(False),
        grounded0=standing,
        location0=-activity.astype(jnp.int32),
        phase=jnp.int32(_PRE),
        ax=acc,
        stack=jnp.zeros(caps.stack_depth, dtype),
        sp=jnp.int32(0),
        plunge=jnp.int32(-1),
        plunge_aw=jnp.zeros(2, dtype),
        clench=jnp.int32(-1),
        clench_alpha=jnp.zeros((), dtype),
        substep=jnp.int32(0),
        action=jnp.asarray(action, dtype),
        taus=jnp.zeros(N, dtype),
        clip_penalty=jnp.zeros((), dtype),
        substeps=jnp.int32(0),
        halvings=jnp.int32(0),
        events=jnp.int32(0),
        capped=jnp.asarray(False),
        done=jnp.asarray(False),
        trips=jnp.int32(0),
    )
    c = _begin_go_ahead(_begin_substep(c, control, caps))

    def cond(c):
        return ~c.done & (c.trips < caps.trips)

    c = jax.lax.while_loop(cond, lambda c: _trip(c, control, caps), c)
    return c._replace(capped=c.capped | ~c.done)
