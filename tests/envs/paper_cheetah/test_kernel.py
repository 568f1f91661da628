"""The fused control step (Pallas, interpret mode on the CPU) against the XLA port.

One batch of ``B`` recorded states (tests/data/halfcheetah_dotrl: the steps
with the most contact and limit changes of four sequences, evenly spaced
ones, and the start, whose accelerations are not yet current) goes through
both physics in one compiled program each; every test reads those programs
(caps are traced, so lowered caps reuse them), about 50 s on a 2-core CPU
with a cold compilation cache. Equality: float64 within
1e-10 (observed 2026-12-21 on a 2-core x86-64 CPU: pos 4.8e-15 m, vel
1.4e-13 m/s, acc 1.2e-11 m/s², tau_w 3.2e-12 N m), identical flags, counts
and ``capped``. Teacher forcing against the recordings uses the port's own
tolerances (test_walker.py). What interpret mode cannot see (Triton's
lowering rules, registers) is tests/kernels/test_paper_cheetah_gpu_compile.py.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from golden import load_sequence
from test_walker import MAX_OUTLIERS, TOL

from acerjax.envs import PaperHalfCheetah
from acerjax.envs.paper_cheetah import events, walker
from acerjax.kernels import paper_cheetah_step

SOURCES = ("random_s1", "bangbang_s1", "smooth_a", "zero_b")
PER_SOURCE = 6  # rows per sequence: B = 24, one compiled batch
EQ_TOL = 1e-10  # kernel vs port, one step, float64


def _rows(seq) -> np.ndarray:
    """The steps whose flags change most, evenly spaced ones and step 0."""
    flags = np.concatenate([seq.block("is_standing"), seq.block("arc_activity")], 1)
    changes = (flags[1:] != flags[:-1]).sum(1)
    busiest = np.argsort(-changes, kind="stable")[: PER_SOURCE // 2]
    spaced = np.array([0, 170, 333])
    return np.concatenate([busiest, spaced])


@pytest.fixture(scope="module")
def batch():
    """``(names, rows, states [B], actions [B, 6])`` from the recordings."""
    names, rows, states, actions = [], [], [], []
    for name in SOURCES:
        seq = load_sequence(name)
        r = _rows(seq)
        names += [name] * len(r)
        rows.append(r)
        states.append(walker.state_from_internal(seq.internal[r], seq.internal_names))
        actions.append(seq.actions[r])
    stacked = jax.tree.map(lambda *x: jnp.concatenate(x), *states)
    return names, np.concatenate(rows), stacked, jnp.asarray(np.concatenate(actions))


def _batched(step):
    return jax.jit(jax.vmap(step, in_axes=(0, 0, None, None)))


@pytest.fixture(scope="module")
def xla_step():
    return _batched(walker.control_step)


@pytest.fixture(scope="module")
def fused_step():
    def step(state, action, control, caps):
        return paper_cheetah_step.control_step(
            state, action, control, caps, interpret=True
        )

    return _batched(step)


@pytest.fixture(scope="module")
def results(batch, xla_step, fused_step):
    """Both physics on the batch, default caps: ``(xla, fused)``."""
    _, _, states, actions = batch
    control, caps = walker.ControlParams(), events.Caps()
    return (
        jax.device_get(xla_step(states, actions, control, caps)),
        jax.device_get(fused_step(states, actions, control, caps)),
    )


def _assert_same(want, got, tol=EQ_TOL):
    (state_w, info_w), (state_g, info_g) = want, got
    for field in ("pos", "vel", "acc", "tau_w", "real_time"):
        a, b = np.asarray(getattr(state_w, field)), np.asarray(getattr(state_g, field))
        assert np.abs(a - b).max() <= tol, (field, np.abs(a - b).max())
    for field in ("is_standing", "arc_activity", "ax_set"):
        np.testing.assert_array_equal(getattr(state_g, field), getattr(state_w, field))
    clip = np.abs(np.asarray(info_w.clip_penalty) - np.asarray(info_g.clip_penalty))
    assert clip.max() <= tol
    for field in ("substeps", "halvings", "events", "solves", "capped"):
        np.testing.assert_array_equal(getattr(info_g, field), getattr(info_w, field))


def test_one_step_matches_the_port(results):
    xla, fused = results
    _assert_same(xla, fused)
    # The batch exercises the event loop: contacts, limits, halvings, the
    # pre-step solve of a start state, and trip counts that differ per
    # environment (each program runs its own).
    info = fused[1]
    assert np.asarray(info.events).sum() > 0 and np.asarray(info.halvings).sum() > 0
    assert len(np.unique(info.solves)) >= 5, info.solves
    assert not np.any(info.capped)


def test_results_do_not_depend_on_the_batch(batch, results, fused_step):
    # The batch reversed: every environment gets the same numbers bit for bit.
    _, _, states, actions = batch
    flip = jax.tree.map(lambda x: x[::-1], (states, actions))
    got = fused_step(*flip, walker.ControlParams(), events.Caps())
    want = jax.tree.map(lambda x: np.asarray(x)[::-1], results[1])
    for a, b in zip(jax.tree.leaves(got), jax.tree.leaves(want), strict=True):
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize(
    "caps",
    [
        events.Caps(active_set_iterations=1, stack_depth=1),
        events.Caps(trips=15),
    ],
    ids=["no-halving-one-iteration", "trips"],
)
def test_caps_and_capped_as_in_the_port(batch, xla_step, fused_step, caps):
    _, _, states, actions = batch
    control = walker.ControlParams()
    want = jax.device_get(xla_step(states, actions, control, caps))
    got = jax.device_get(fused_step(states, actions, control, caps))
    capped = np.asarray(got[1].capped)
    assert capped.any() and not capped.all()
    _assert_same(want, got)


def test_teacher_forcing_matches_the_recordings(batch, results):
    # The port's tolerances (test_walker.py): pos and vel within TOL, acc
    # within 1e-6, flags identical but for a few grazing events.
    names, rows, _, _ = batch
    states, _ = results[1]
    flag_steps = []
    for name in SOURCES:
        seq = load_sequence(name)
        at = np.flatnonzero(np.asarray(names) == name)
        ref = walker.state_from_internal(seq.internal[rows[at] + 1], seq.internal_names)
        got = jax.tree.map(lambda x, at=at: np.asarray(x)[at], states)
        assert np.abs(got.pos - ref.pos).max() <= TOL, name
        assert np.abs(got.vel - ref.vel).max() <= TOL, name
        assert np.abs(got.acc - ref.acc).max() < 1e-6, name
        real_time = seq.internal[rows[at] + 1, seq.internal_names.index("real_time")]
        np.testing.assert_allclose(got.real_time, real_time, rtol=0, atol=1e-12)
        differ = (got.is_standing != np.asarray(ref.is_standing)).any(1) | (
            got.arc_activity != np.asarray(ref.arc_activity)
        ).any(1)
        flag_steps += [(name, int(rows[at][k])) for k in np.flatnonzero(differ)]
    assert len(flag_steps) <= MAX_OUTLIERS, flag_steps


def test_environment_physics_field(batch):
    with pytest.raises(ValueError, match="physics"):
        PaperHalfCheetah(physics="mujoco")
    fused, xla = PaperHalfCheetah(physics="pallas"), PaperHalfCheetah()
    assert "physics='pallas'" in repr(fused) and xla.physics == "xla"
    assert fused._control_step is paper_cheetah_step.control_step
    # A vmapped environment step traces to the XLA physics' shapes and dtypes
    # (the physics is the one the tests above compare; compiling the whole
    # environment step again would double this module's time).
    _, _, states, actions = batch
    _, env_states = jax.vmap(fused.reset_to)(states)
    params = fused.default_params

    def shapes(env):
        step = jax.vmap(env.step, in_axes=(None, 0, 0, None))
        return jax.eval_shape(step, jax.random.key(0), env_states, actions, params)

    want, got = shapes(xla), shapes(fused)
    assert jax.tree.structure(got) == jax.tree.structure(want)
    for a, b in zip(jax.tree.leaves(got), jax.tree.leaves(want), strict=True):
        assert (a.shape, a.dtype) == (b.shape, b.dtype)
