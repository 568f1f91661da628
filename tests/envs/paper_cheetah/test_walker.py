"""The JAX port of dotRL's half-cheetah dynamics against the original C# runs.

Reference: tests/data/halfcheetah_dotrl (7 sequences of 500 control steps
recorded from dotRL's simulator compiled with Mono; README.md there). Every
rollout goes through one compiled function (``_rollout``: a scan of
``control_step`` that either restarts each step from a recorded state, i.e.
teacher forcing, or carries its own state, a free run), so the file compiles
once.

Tolerances. Teacher forcing restarts every step from the recorded state, so
only one step's rounding differs: XLA contracts multiply-adds into FMAs and
its asin/acos/atan differ from glibc's in the last bit, where the C# is
bit-reproducible. Observed on a 2-core x86-64 CPU (2026-12-18): max |Δpos|
2.7e-13 m, |Δvel| 1.6e-11 m/s, |Δacc| 6.3e-10 m/s², no flag differs, on all
3500 steps; the tolerance 1e-9 (pos, vel) leaves 3 orders of margin and no
step is an outlier. Free runs diverge once contacts start (the README
measures a 1-ulp perturbation growing to 1e-6 within 126-185 steps with
random actions), so they are held to 1e-9 only before the first event.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from golden import SEQUENCES, layout, load_sequence

from acerjax.envs.paper_cheetah import events, model, walker

T = 500
TOL = 1e-9  # pos [m] and vel [m/s], one teacher-forced step
# Outlier steps (name, t) beyond TOL under teacher forcing: none observed; a
# few are allowed for other CPUs' FMA/libm rounding at an event threshold.
MAX_OUTLIERS = 3


@jax.jit
def _rollout(forced, actions, teacher, caps):
    """Scan of control_step over ``[T]``; step t starts from ``forced[t]`` where
    ``teacher[t]``, else from the previous step's result."""

    def body(state, x):
        start, action, use = x
        state = jax.tree.map(lambda f, s: jnp.where(use, f, s), start, state)
        new, info = walker.control_step(state, action, walker.ControlParams(), caps)
        return new, (new, info)

    first = jax.tree.map(lambda x: x[0], forced)
    _, out = jax.lax.scan(body, first, (forced, actions, teacher))
    return out


def _forced_states(seq):
    return walker.state_from_internal(seq.internal[:T], seq.internal_names)


def _teacher(name, caps=None):
    caps = events.Caps() if caps is None else caps
    seq = load_sequence(name)
    return _rollout(
        _forced_states(seq), jnp.asarray(seq.actions), jnp.ones(T, bool), caps
    )


def _free(forced, actions):
    teacher = jnp.zeros(T, bool).at[0].set(True)
    return _rollout(forced, jnp.asarray(actions), teacher, events.Caps())


@pytest.fixture(scope="module")
def teacher_runs():
    """name → (states [T] after each step, StepInfo [T]) under teacher forcing."""
    return {name: _teacher(name) for name in SEQUENCES}


@pytest.fixture(scope="module")
def free_runs():
    """name → (states, infos) of the recorded actions from internal[0]."""
    out = {}
    for name in SEQUENCES:
        seq = load_sequence(name)
        out[name] = _free(_forced_states(seq), seq.actions)
    return out


def _errors(states, seq):
    ref = walker.state_from_internal(seq.internal[1:], seq.internal_names)
    d = lambda a, b: np.abs(np.asarray(a) - np.asarray(b)).reshape(T, -1).max(axis=1)
    flags = (np.asarray(states.is_standing) != np.asarray(ref.is_standing)).any(1) | (
        np.asarray(states.arc_activity) != np.asarray(ref.arc_activity)
    ).any(1)
    return d(states.pos, ref.pos), d(states.vel, ref.vel), d(states.acc, ref.acc), flags


def test_model_constants_match_recording():
    m = layout()["model"]
    np.testing.assert_array_equal(model.MASSES, m["mass_kg"])
    np.testing.assert_array_equal(model.LINK_LENGTHS, m["link_length_m"])
    for j, (lo, hi) in m["arc_limits_rad"].items():
        assert (model.MIN_ARCS[int(j)], model.MAX_ARCS[int(j)]) == (lo, hi)
    np.testing.assert_array_equal(model.ACTUATED, m["actuated_joints_p"])
    np.testing.assert_array_equal(
        model.NOMINAL_ARCS, m["nominal_arcs_rad_joints_1_to_8"]
    )
    np.testing.assert_array_equal(
        model.SUBSTEP_DTS, layout()["internal_substeps_per_control_step"]["dt"]
    )


def test_start_state_is_recorded_row_zero():
    seq = load_sequence("zero_a")
    ref = walker.state_from_internal(seq.internal[0], seq.internal_names)
    start = walker.start_state()
    np.testing.assert_array_equal(start.pos, ref.pos)  # same libm cos/sin
    np.testing.assert_array_equal(start.vel, ref.vel)
    assert not bool(start.ax_set) and not np.any(start.is_standing)
    # The always-stiff targets as PutInPosition computes them (+π for joint 5).
    _, stiff = walker.start_pose()
    arc_w = seq.block("arc_w")[0]
    np.testing.assert_array_equal(stiff[4:6], arc_w[4:6])
    np.testing.assert_array_equal(model.ALWAYS_STIFF_ARC_W[4:6], arc_w[4:6])


@pytest.mark.parametrize("name", ["smooth_b", "bangbang_s1"])
def test_link_helpers_match_recorded_obs(name):
    seq = load_sequence(name)
    states = walker.state_from_internal(seq.internal, seq.internal_names)
    r = np.asarray(jax.vmap(walker.link_directions)(states))
    np.testing.assert_allclose(r, seq.block("link_r"), rtol=0, atol=1e-15)
    omega = np.asarray(jax.vmap(walker.link_arc_velocities)(states))
    links = [0, *model.ACTUATED]  # obs columns 10..30: (r.x, r.y, ω) per link
    obs_omega = seq.obs[:, 12::3]
    np.testing.assert_allclose(omega[:, links], obs_omega, rtol=1e-13, atol=1e-12)
    moved = walker.translate(states, -5.0)
    np.testing.assert_array_equal(moved.pos[..., 1], states.pos[..., 1])
    np.testing.assert_allclose(moved.pos[..., 0], states.pos[..., 0] - 5.0)


def test_teacher_forced_steps_match(teacher_runs):
    outliers, flag_steps, worst = [], [], np.zeros(3)
    for name in SEQUENCES:
        seq = load_sequence(name)
        states, info = teacher_runs[name]
        assert not np.any(info.capped), name
        dp, dv, da, flags = _errors(states, seq)
        worst = np.maximum(worst, [dp.max(), dv.max(), da.max()])
        outliers += [(name, int(t)) for t in np.flatnonzero((dp > TOL) | (dv > TOL))]
        flag_steps += [(name, int(t)) for t in np.flatnonzero(flags)]
        real_time = seq.internal[1:, seq.internal_names.index("real_time")]
        np.testing.assert_allclose(states.real_time, real_time, rtol=0, atol=1e-12)
        # The clipping penalty is the part of the reward that internal rows
        # cannot give (sequences.json: stored minus recomputed reward).
        penalty = np.asarray(info.clip_penalty)
        checks = seq.stats["checks"]
        # (-1e-12: one random_s1 step has u = 1 + 1 ulp here, -2e-18 penalty)
        nonzero = int((penalty < -1e-12).sum())
        assert nonzero == checks["steps_with_nonzero_clip_penalty"], name
        assert abs(penalty.min() - checks["reward_residual_min"]) <= 1e-9, name
        # TauW enters the reward where a joint is held at a limit.
        ref_tau = np.nan_to_num(seq.block("tau_w")[1:])
        held = seq.block("arc_activity")[1:] != 0
        np.testing.assert_allclose(
            np.asarray(states.tau_w)[held], ref_tau[held], rtol=1e-7, atol=1e-7
        )
    steps = len(SEQUENCES) * T
    assert 1 - len(outliers) / steps >= 0.99
    assert len(outliers) <= MAX_OUTLIERS, outliers
    assert len(flag_steps) <= MAX_OUTLIERS, flag_steps
    assert worst[2] < 1e-6, worst  # acc [m/s²], magnitudes up to ~1e3


def test_event_counts_match_recording(teacher_runs, free_runs):
    # sequences.json: counts of the C# run; zero_b's include its 25-step prefix,
    # which test_zero_b_prefix replays. Teacher-forced sums agree exactly except
    # bangbang_s1 (15178 vs 15173 sub-steps, 1050 vs 1045 events: five extra
    # grazing contacts that change nothing else, see the flags test).
    for name in SEQUENCES:
        stats = load_sequence(name).stats
        _, info = teacher_runs[name]
        got = {
            "substeps_total": int(info.substeps.sum()),
            "halvings": int(info.halvings.sum()),
            "events": int(info.events.sum()),
        }
        if stats["counters_include_prefix"]:
            prefix = _prefix_infos()
            for key, field in zip(got, ("substeps", "halvings", "events"), strict=True):
                got[key] += int(
                    np.asarray(getattr(prefix, field))[: stats["prefix_steps"]].sum()
                )
        for key, value in got.items():
            want = stats[key]
            assert abs(value - want) <= max(1, 0.005 * want), (name, key, value, want)


@functools.cache
def _prefix_run():
    actions = np.zeros((T, 6))
    actions[:25] = [0.8, -0.8, 0.8, -0.8, 0.8, -0.8]
    start = walker.start_state()
    forced = jax.tree.map(lambda x: jnp.broadcast_to(x, (T, *x.shape)), start)
    return _free(forced, actions)


def _prefix_infos():
    return _prefix_run()[1]


def test_zero_b_prefix_reaches_recorded_start():
    # zero_b starts after 25 unrecorded steps of [0.8, -0.8, ...] from the start.
    states, info = _prefix_run()
    seq = load_sequence("zero_b")
    ref = walker.state_from_internal(seq.internal[0], seq.internal_names)
    at = jax.tree.map(lambda x: x[24], states)
    assert int(info.events[:25].sum()) > 0  # the prefix lands and hits limits
    np.testing.assert_allclose(at.pos, ref.pos, rtol=0, atol=1e-9)
    np.testing.assert_allclose(at.vel, ref.vel, rtol=0, atol=1e-7)
    np.testing.assert_array_equal(at.is_standing, ref.is_standing)
    np.testing.assert_array_equal(at.arc_activity, ref.arc_activity)


# Free runs from internal[0] (observed 2026-12-18, 2-core x86-64 CPU): zero_*
# and smooth_* stay within 1.9e-10 m of the recording for all 500 steps;
# random_s1/s2 within 1e-9 m for 178/182 steps, bangbang_s1 for 83, then they
# diverge chaotically (1e-6 m at steps 326/375/134). The bounds below leave
# room for other CPUs' last-bit rounding.
SMOOTH = ("zero_a", "zero_b", "smooth_a", "smooth_b")
EXACT_STEPS = 50  # every sequence within TOL this long
CLOSE_STEPS = 100  # and within 1e-6 m this long


def test_free_runs(free_runs):
    for name in SEQUENCES:
        seq = load_sequence(name)
        states, info = free_runs[name]
        assert not np.any(info.capped), name
        dp, dv, _, flags = _errors(states, seq)
        assert int(np.asarray(info.events)[:EXACT_STEPS].sum()) > 0, name
        assert np.all(dp[:EXACT_STEPS] <= TOL), (name, dp[:EXACT_STEPS].max())
        assert np.all(dv[:EXACT_STEPS] <= 100 * TOL), (name, dv[:EXACT_STEPS].max())
        assert not np.any(flags[:EXACT_STEPS]), name
        assert np.all(dp[:CLOSE_STEPS] <= 1e-6), (name, dp[:CLOSE_STEPS].max())
        if name in SMOOTH:  # no divergence without large random actions
            assert dp.max() <= 1e-8 and not np.any(flags), (name, dp.max())
        # Coarse statistics over the whole run (after divergence the C# run
        # is one sample of the chaos): mean and spread of the forward trunk
        # speed obs[:, 4], mean trunk height obs[:, 3]. Observed worst:
        # bangbang_s1, speed 0.381 vs 0.300 m/s, height 0.483 vs 0.471 m.
        speed = 0.5 * (
            np.asarray(states.vel[:, 3, 0]) + np.asarray(states.vel[:, 4, 0])
        )
        height = 0.5 * (
            np.asarray(states.pos[:, 3, 1]) + np.asarray(states.pos[:, 4, 1])
        )
        ref_speed, ref_height = seq.obs[1:, 4], seq.obs[1:, 3]
        assert abs(speed.mean() - ref_speed.mean()) <= 0.1, name
        assert abs(speed.std() - ref_speed.std()) <= 0.1 * ref_speed.std(), name
        assert abs(height.mean() - ref_height.mean()) <= 0.03, name


def test_caps_stop_the_loops_instead_of_hanging():
    # random_s1 needs halvings and active-set re-solves: with one active-set
    # iteration and no room to halve, steps report `capped` but finish.
    _, info = _teacher("random_s1", events.Caps(active_set_iterations=1, stack_depth=1))
    capped = np.asarray(info.capped)
    assert capped.any() and not capped.all()
    assert int(np.asarray(info.halvings).sum()) == 0
    # A trip budget below the 10 sub-steps' needs stops every step, and returns.
    _, info = _teacher("zero_a", events.Caps(trips=3))
    assert np.all(np.asarray(info.capped)) and np.all(np.asarray(info.solves) == 3)
    with pytest.raises(ValueError, match="Caps.stack_depth"):
        events.validate_caps(events.Caps(stack_depth=events.STACK_SIZE + 1))


def test_control_params_validation_names_the_field():
    walker.validate_control_params(walker.ControlParams())
    with pytest.raises(ValueError, match="ControlParams.max_taus"):
        walker.validate_control_params(walker.ControlParams(max_taus=jnp.ones(5)))
    with pytest.raises(ValueError, match="ControlParams.kd"):
        walker.validate_control_params(walker.ControlParams(kd=-1.0))
    events.validate_caps(events.Caps())
    with pytest.raises(ValueError, match="Caps.trips"):
        events.validate_caps(events.Caps(trips=0))
