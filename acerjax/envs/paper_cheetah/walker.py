"""dotRL's 2-D walker (``Manipulators.cs`` A2DWalker): state, start, control step.

The state carried between control steps, the start pose, the control step
(``HalfCheetah.cs`` PerformAction: 10 sub-steps of StabilizedPD torques,
:mod:`.control`, each integrated by the event-driven ``GoAhead``,
:mod:`.events`) and the link quantities the observation reads. Everything is
float64 when ``jax_enable_x64`` is on (the port matches the C# only in
float64); this module never changes JAX's global configuration.

    state = start_state()
    state, info = jax.jit(control_step)(state, action, ControlParams())
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import NamedTuple

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np

from acerjax.envs.paper_cheetah import events, geometry, model


@flax.struct.dataclass
class WalkerState:
    """Everything the simulator carries from one control step to the next.

    Attributes:
      pos: ``[10, 2]`` joint positions (x, y) [m]; y = 0 is the ground.
      vel: ``[10, 2]`` joint velocities [m/s].
      acc: ``[10, 2]`` accelerations of the last constraint solve [m/s^2]; used
        as they are by the next sub-step when ``ax_set``.
      is_standing: ``[10]`` bool, the joint is pinned to the ground.
      arc_activity: ``[10]`` int32 in {-1, 0, 1}: -1 held stiff at its upper arc
        limit, +1 at its lower one, 0 free (``jI[i].ArcActivity``).
      tau_w: ``[10]`` constraint torque of the last solve [N m]
        (``AJointActive.TauW``; the reward's overload term uses it where
        ``arc_activity != 0``).
      ax_set: ``()`` bool, ``acc`` is current (False only after the start).
      real_time: ``()`` simulated time [s] (``A2DWalker.RealTime``).

    The rest of the C# state follows from these between control steps: a
    joint is led (zero prescribed acceleration) and grounded iff standing, its
    ``ArcLocation`` is ``-arc_activity``, its stiff target arc is the limit
    that ``arc_activity`` names (or :data:`model.ALWAYS_STIFF_ARC_W`), and the
    link vectors are functions of ``pos``.
    """

    pos: jax.Array
    vel: jax.Array
    acc: jax.Array
    is_standing: jax.Array
    arc_activity: jax.Array
    tau_w: jax.Array
    ax_set: jax.Array
    real_time: jax.Array


def _default_max_taus() -> jax.Array:
    return jnp.asarray(model.MAX_TAUS)


@flax.struct.dataclass
class ControlParams:
    """The StabilizedPD control law of ``HalfCheetah.cs`` (dotRL's defaults).

    Per sub-step, for actuated joint ``p[i]`` with relative arc error ``e`` to
    its nominal arc and arc rate ``ė``:
    ``u = atan(-kp·e - kd·ė)·2/π + action[i]``, torque ``clip(u, ±1)·max_taus[i]``.
    The sub-step and control-step lengths are the static
    :data:`model.SUBSTEP_DTS` (0.002 s) and :data:`model.EXTERNAL_DT` (0.02 s).

    Attributes:
      kp: ``()`` proportional gain (HalfCheetah.cs:15).
      kd: ``()`` derivative gain (HalfCheetah.cs:17).
      max_taus: ``[6]`` torque scale per actuated joint [N m] (HalfCheetah.cs:67).
      tau_penalty: ``()`` weight of the clipping penalty (HalfCheetah.cs:35).
    """

    kp: float | jax.Array = 2.0
    kd: float | jax.Array = 0.05
    max_taus: jax.Array = dataclasses.field(default_factory=_default_max_taus)
    tau_penalty: float | jax.Array = 0.05


def validate_control_params(params: ControlParams) -> None:
    """Raises ValueError naming the field if ``params`` (concrete) is not usable."""
    if np.shape(params.max_taus) != (6,):
        shape = np.shape(params.max_taus)
        raise ValueError(f"ControlParams.max_taus must have shape (6,), got {shape}")
    for name in ("kp", "kd", "tau_penalty"):
        value = np.asarray(getattr(params, name))
        if value.shape != () or not np.isfinite(value) or value < 0:
            raise ValueError(f"ControlParams.{name} must be a finite scalar >= 0")
    if not np.all(np.asarray(params.max_taus) > 0):
        raise ValueError("ControlParams.max_taus must be > 0")


class StepInfo(NamedTuple):
    """Per control step diagnostics.

    Attributes:
      clip_penalty: ``()`` the reward's clipping term,
        ``-Σ_substeps Σ_i tau_penalty·|clip(u_i) - u_i|·dt/EXTERNAL_DT`` (<= 0),
        summed in the C# order (the reward starts from it).
      substeps: ``()`` int32, integrator calls (PrvGoAhead invocations).
      halvings: ``()`` int32, sub-steps split in two.
      events: ``()`` int32, ground contacts and arc-limit impacts.
      capped: ``()`` bool, some loop hit its cap; the step is then not the C#
        one (which would have thrown or recursed further).
      solves: ``()`` int32, chain solves (the while loop's trips; its cost).
    """

    clip_penalty: jax.Array
    substeps: jax.Array
    halvings: jax.Array
    events: jax.Array
    capped: jax.Array
    solves: jax.Array


# ---------------------------------------------------------------- link helpers


def link_directions(state: WalkerState) -> jax.Array:
    """``[9, 2]`` unit vectors of the links (``NextLink.r``; the observation's r).

    ``PostCalculate`` (AJoints.cs): ``r = rl / |rl|`` with ``rl = x[k+1] - x[k]``.
    """
    r, _ = geometry.links(state.pos)
    return r


def link_arc_velocities(state: WalkerState) -> jax.Array:
    """``[9]`` angular velocity of each link, ``(v[k+1] - v[k])·L_k`` [rad/s].

    ``AJoint.GetLinkArcVelocity`` (AJoints.cs), the observation's ω; it uses
    the actual link length (through L), not the nominal one.
    """
    _, big_l = geometry.links(state.pos)
    return geometry.dot(state.vel[1:] - state.vel[:-1], big_l)


def translate(state: WalkerState, dx: jax.ArrayLike) -> WalkerState:
    """Shifts the walker by ``dx`` metres along x (A2DWalker.Translate).

    PerformAction shifts it by -5 m when joint 4 passes x = 6 (HalfCheetah.cs:170).
    """
    dtype = state.pos.dtype
    shift = jnp.stack([jnp.asarray(dx, dtype), jnp.zeros((), dtype)])
    return state.replace(pos=state.pos + shift)


# ---------------------------------------------------------------- start pose


def _angle_to_np(a: tuple[float, float], b: tuple[float, float]) -> float:
    """AVector2D.AngleTo in float64 NumPy (the start pose is built on the host)."""
    l_prod = np.sqrt((a[0] * a[0] + a[1] * a[1]) * (b[0] * b[0] + b[1] * b[1]))
    sin = (a[0] * b[1] - a[1] * b[0]) / l_prod
    cos = (a[0] * b[0] + a[1] * b[1]) / l_prod
    if sin >= 0.7:
        return float(np.arccos(cos))
    if cos >= 0.7:
        return float(np.arcsin(sin))
    if sin <= -0.7:
        return float(-np.arccos(cos))
    if sin < 0:
        return float(-np.pi - np.arcsin(sin))
    return float(np.pi - np.arcsin(sin))


def start_pose() -> tuple[np.ndarray, np.ndarray]:
    """PutInPosition (Manipulators.cs:544-594) with StartEpisode's arguments.

    Returns:
      pos: ``[10, 2]`` float64 joint positions.
      stiff_arcs: ``[10]`` ArcW the always-stiff joints get (NaN elsewhere).
    """
    x = np.array(model.START_X0, dtype=np.float64)
    r1 = np.array(model.START_R0, dtype=np.float64)
    r = [r1 / np.sqrt(r1[0] * r1[0] + r1[1] * r1[1])]
    arc = _angle_to_np((1.0, 0.0), (r1[0], r1[1]))
    pos = [x.copy()]
    x = x + r[0] * model.LINK_LENGTHS[0]
    for i in range(1, model.N_JOINTS - 1):
        pos.append(x.copy())
        arc += min(max(model.MIN_ARCS[i], model.NOMINAL_ARCS[i - 1]), model.MAX_ARCS[i])
        r.append(np.array([np.cos(arc), np.sin(arc)]))
        x = x + r[i] * model.LINK_LENGTHS[i]
    pos.append(x.copy())
    stiff = np.full(model.N_JOINTS, np.nan)
    for i in np.flatnonzero(model.ALWAYS_STIFF):
        # BecomeStiff(GetArc()) runs before PostCalculate: on the r set above.
        stiff[i] = _angle_to_np(tuple(r[i - 1]), tuple(r[i]))
    return np.stack(pos), stiff


def start_state() -> WalkerState:
    """StartEpisode: joint 0 at (0, 0.1), at rest, nominal arcs, nothing standing."""
    pos, _ = start_pose()
    dtype = jnp.asarray(0.0).dtype
    zeros = jnp.zeros((model.N_JOINTS, 2), dtype)
    return WalkerState(
        pos=jnp.asarray(pos, dtype),
        vel=zeros,
        acc=zeros,
        is_standing=jnp.zeros(model.N_JOINTS, bool),
        arc_activity=jnp.zeros(model.N_JOINTS, jnp.int32),
        tau_w=jnp.zeros(model.N_JOINTS, dtype),
        ax_set=jnp.asarray(False),
        real_time=jnp.zeros((), dtype),
    )


def state_from_internal(row: np.ndarray, names: Sequence[str]) -> WalkerState:
    """One recorded dotRL internal row ``[268]`` → the state (teacher forcing).

    Args:
      row: ``[268]`` (or ``[T, 268]`` for a batch) float64, the ``internal``
        array of ``tests/data/halfcheetah_dotrl``.
      names: ``[268]`` its column names (``internal_names``).
    """
    row = np.asarray(row, dtype=np.float64)
    col = {str(n): i for i, n in enumerate(names)}
    lead = row.shape[:-1]

    def block(name: str, width: int) -> np.ndarray:
        k = col[f"{name}[0].x"] if f"{name}[0].x" in col else col[f"{name}[0]"]
        return row[..., k : k + width]

    dtype = jnp.asarray(0.0).dtype
    vec = lambda name: jnp.asarray(block(name, 20).reshape(*lead, 10, 2), dtype)
    return WalkerState(
        pos=vec("pos"),
        vel=vec("vel"),
        acc=vec("acc"),
        is_standing=jnp.asarray(block("is_standing", 10) > 0),
        arc_activity=jnp.asarray(np.rint(block("arc_activity", 10)).astype(np.int32)),
        tau_w=jnp.asarray(np.nan_to_num(block("tau_w", 10)), dtype),
        ax_set=jnp.asarray(row[..., col["ax_set"]] > 0),
        real_time=jnp.asarray(row[..., col["real_time"]], dtype),
    )


DEFAULT_CAPS = events.Caps()


def control_step(
    state: WalkerState,
    action: jax.Array,
    control: ControlParams,
    caps: events.Caps = DEFAULT_CAPS,
) -> tuple[WalkerState, StepInfo]:
    """One 0.02 s control step (HalfCheetah.cs PerformAction, the physics part).

    Args:
      state: the walker.
      action: ``[6]`` added to the PD term of joints p = 1, 2, 3, 6, 7, 8; NOT
        clipped (the clipping happens on ``u`` and is penalised, as in C#).
      control: the control law's parameters.
      caps: the loops' bounds (a pytree; the defaults are the C# ones).

    Returns:
      The state after the 10 sub-steps, and :class:`StepInfo`.
    """
    c = events.run_control_step(state, action, control, caps)
    new = WalkerState(
        pos=c.pos,
        vel=c.vel,
        acc=c.acc,
        is_standing=c.standing,
        arc_activity=c.activity,
        tau_w=c.tau_w,
        ax_set=c.ax_set,
        real_time=c.real_time,
    )
    info = StepInfo(
        clip_penalty=c.clip_penalty,
        substeps=c.substeps,
        halvings=c.halvings,
        events=c.events,
        capped=c.capped,
        solves=c.trips,
    )
    return new, info
