"""The fused octopus control step (Pallas) against the XLA physics and the goldens.

Interpret mode runs the kernel on the CPU; the deviceless compile for an H100
checks what interpret mode cannot (Triton's lowering rules) and needs the CUDA
plugin of the installed jax (skipped without it).
"""

from __future__ import annotations

import functools
import importlib.util
import json
import os
import pathlib
import subprocess
import sys

import jax
import numpy as np
import pytest

from acerjax.envs.octopus import OctopusArm, constants, physics_step
from acerjax.kernels.octopus_step import octopus_step

# Golden tolerances: the same as tests/envs/test_octopus_physics.py (the XLA
# physics' own check against the ICML'06 recordings).
F64_POS_TOL, F64_VEL_TOL = 1e-6, 1e-5
F32_POS_TOL, F32_VEL_TOL = 2e-2, 0.15
F32_POS_MEDIAN_TOL = 1e-4

_in_axes = (None, 0, 0, 0)
_xla_step = jax.jit(jax.vmap(physics_step, in_axes=_in_axes))


@functools.cache
def _fused_step(block_arms: int):
    step = functools.partial(octopus_step, block_arms=block_arms, interpret=True)
    return jax.jit(jax.vmap(step, in_axes=_in_axes))


def _states(n: int = 8):
    """Perturbed arms ``[n, 22, 2]`` moving, activations ``[n, 30]`` partly out of
    [0, 1]; arm 1 squashed (repulsion active), arm 2 with a node above the
    surface (no buoyancy), arm 3 with a zero-length dorsal muscle (the step
    goes non-finite there, in the reference too)."""
    rng = np.random.default_rng(0)
    pos = np.broadcast_to(constants.INITIAL_POSITIONS, (n, 22, 2)).copy()
    free = constants.FREE_MASK.reshape(-1)
    pos[:, free] += rng.normal(0, 0.05, (n, 20, 2))
    vel = rng.normal(0, 0.05, (n, 22, 2))
    pos[1, constants.lower(5)] = pos[1, constants.upper(5)] + [0.05, -0.3]
    pos[1, constants.upper(7)] = pos[1, constants.lower(8)] + [0.2, 0.1]
    pos[2, constants.upper(10)] = [9.0, 12.5]
    pos[3, constants.upper(3)] = pos[3, constants.upper(2)]
    act = rng.uniform(-0.3, 1.3, (n, 30))
    return pos, vel, act


def _errors(got, want):
    """Max and median |error| of (positions, velocities) pairs, over the values
    that are finite; both must be non-finite at the same places."""
    errors = []
    for g, w in zip(got, want, strict=True):
        g, w = np.asarray(g, np.float64), np.asarray(w, np.float64)
        np.testing.assert_array_equal(np.isfinite(g), np.isfinite(w))
        errors.append(np.abs(g - w)[np.isfinite(w)])
    return errors[0].max(), errors[1].max(), np.median(errors[0])


def test_one_control_step_matches_xla_physics_float64():
    with jax.enable_x64(True):
        params = OctopusArm().default_params
        pos, vel, act = _states()
        want = _xla_step(params, pos, vel, act)
        got = _fused_step(4)(params, pos, vel, act)
        assert got[0].dtype == got[1].dtype == np.float64
        # Arm 3 fails alone: its block neighbours stay finite.
        finite = np.isfinite(np.asarray(got[0])).all((1, 2))
        assert not finite[3] and finite[[0, 1, 2, 4, 5, 6, 7]].all()
        # Measured 1.0e-12 (positions) and 2.1e-11 (velocities): float64
        # round-off through 100 force evaluations; the repulsion sum is in
        # another order.
        pos_err, vel_err, _ = _errors(got, want)
        assert pos_err < 1e-10, pos_err
        assert vel_err < 1e-9, vel_err
        # The squashed arm moves differently without repulsion (the check
        # exercises it), and the kernel follows that too.
        off = params.replace(repulsion_constant=0.0)
        want_off = _xla_step(off, pos[1:2], vel[1:2], act[1:2])[0]
        assert np.abs(np.asarray(want_off) - np.asarray(want[0][1:2])).max() > 1e-3
        got_off = _fused_step(4)(off, pos[1:2], vel[1:2], act[1:2])[0]
        np.testing.assert_allclose(got_off, want_off, atol=1e-10)


def test_one_control_step_matches_xla_physics_float32():
    params = OctopusArm().default_params
    pos, vel, act = (a.astype(np.float32) for a in _states())
    want = _xla_step(params, pos, vel, act)
    got = _fused_step(1)(params, pos, vel, act)
    assert got[0].dtype == got[1].dtype == np.float32
    _errors(got, want)  # the same arm is non-finite
    # float32 rounding is amplified by the square-root pressure law: the
    # reference itself moves by up to 2e-3 when its input positions move by one
    # ulp. Per arm, the kernel stays within 5x that sensitivity (measured: at
    # most 3x; max error 2.9e-3, most arms 1e-6 to 1e-4).
    err = np.abs(np.asarray(got[0]) - np.asarray(want[0])).max((1, 2))
    sensitivity = np.zeros_like(err)
    for direction in (np.inf, -np.inf):
        moved = _xla_step(params, np.nextafter(pos, np.float32(direction)), vel, act)
        change = np.abs(np.asarray(moved[0]) - np.asarray(want[0])).max((1, 2))
        sensitivity = np.maximum(sensitivity, change)
    finite = np.isfinite(err)
    assert finite.sum() == len(err) - 1
    bound = 5 * sensitivity[finite] + 1e-5
    assert np.all(err[finite] < bound), (err, sensitivity)


def _teacher_forced(golden, dtype, block_arms):
    """Every recorded state stepped once with its action, against the next one."""
    params = OctopusArm().default_params
    cat = lambda key, sl: np.concatenate([g[key][sl] for g in golden.values()])
    pos, vel = cat("positions", slice(None, -1)), cat("velocities", slice(None, -1))
    act = cat("actions", slice(None))
    want = cat("positions", slice(1, None)), cat("velocities", slice(1, None))
    got = _fused_step(block_arms)(
        params, pos.astype(dtype), vel.astype(dtype), act.astype(dtype)
    )
    assert got[0].dtype == dtype
    return _errors(got, want)


def test_teacher_forced_golden_float64(octopus_golden):
    # 1400 arms, blocks of 16: the last block is partly empty (masked).
    with jax.enable_x64(True):
        pos_err, vel_err, _ = _teacher_forced(octopus_golden, np.float64, 16)
    assert pos_err < F64_POS_TOL, pos_err
    assert vel_err < F64_VEL_TOL, vel_err


def test_teacher_forced_golden_float32(octopus_golden):
    pos_err, vel_err, median = _teacher_forced(octopus_golden, np.float32, 8)
    assert pos_err < F32_POS_TOL, pos_err
    assert vel_err < F32_VEL_TOL, vel_err
    assert median < F32_POS_MEDIAN_TOL, median


def test_unbatched_and_nested_vmap_calls_are_the_batched_kernel():
    params = OctopusArm().default_params.replace(n_substeps=2)
    pos, vel, act = (a.astype(np.float32) for a in _states(4))
    flat = _fused_step(1)(params, pos, vel, act)
    single = octopus_step(params, pos[2], vel[2], act[2], interpret=True)
    # Separately compiled (interpret mode): equal to float32 round-off.
    np.testing.assert_allclose(single[0], flat[0][2], rtol=1e-5, atol=1e-6)
    nested = jax.vmap(_fused_step(1), in_axes=(None, 0, 0, 0))(
        params, *(a.reshape((2, 2) + a.shape[1:]) for a in (pos, vel, act))
    )
    np.testing.assert_allclose(
        np.asarray(nested[1]).reshape(4, 22, 2), flat[1], rtol=1e-5, atol=1e-6
    )


def test_refuses_batched_parameters_and_bad_blocks():
    params = OctopusArm().default_params
    pos = np.asarray(constants.INITIAL_POSITIONS, np.float32)
    batched = params.replace(pressure=np.array([10.0, 12.0], np.float32))
    axes = jax.tree.map(lambda _: None, params).replace(pressure=0)
    step = functools.partial(octopus_step, interpret=True)
    with pytest.raises(ValueError, match="physical parameters"):
        jax.vmap(step, in_axes=(axes, None, None, None))(
            batched, pos, 0 * pos, np.zeros(30)
        )
    with pytest.raises(ValueError, match="block_arms"):
        octopus_step(params, pos, 0 * pos, np.zeros(30), block_arms=3)


# --- the benchmark script: deviceless compile for the H100, CPU smoke run ----

BENCH = (
    pathlib.Path(__file__).resolve().parents[2]
    / "experiments"
    / "bench_fused_octopus.py"
)


def _run_bench(tmp_path, *args) -> list[dict]:
    out = tmp_path / "bench.json"
    # JAX_PLATFORMS=cpu: an installed CUDA plugin must not look for a GPU.
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    subprocess.run(
        [sys.executable, str(BENCH), *args, "--json", str(out)], check=True, env=env
    )
    return json.loads(out.read_text())["rows"]


@pytest.mark.slow
def test_compiles_for_h100_as_one_triton_kernel(tmp_path):
    # What interpret mode cannot check: Triton lowers and compiles the kernel
    # (power-of-two blocks, no slices of loaded values, float64 included).
    if importlib.util.find_spec("jax_cuda12_plugin") is None:
        # Part of the test extra (acerjax[gpu-compile]): fail, never skip.
        pytest.fail("needs jax's CUDA plugin: pip install -e '.[gpu-compile]'")
    target = BENCH.parent / "gpu_targets" / "h100_sxm.txtpb"
    rows = _run_bench(tmp_path, "--deviceless", str(target), "--batches", "64")
    assert [r["dtype"] for r in rows] == ["float32", "float64"]
    for r in rows:
        # One launch per control step (the coefficient table folds away for
        # constant parameters).
        assert r["triton_kernels"] == 1 and r["fusions"] == 0, r


@pytest.mark.slow
def test_benchmark_rows_on_the_cpu(tmp_path):
    rows = _run_bench(
        tmp_path,
        *("--batches", "3", "--dtypes", "float32", "--steps", "2", "--repeats", "1"),
        *("--sweep", "2x4", "--sweep-batches", "3"),
    )
    assert [(r["impl"], r["block_arms"]) for r in rows] == [
        ("xla", None),
        ("fused", 1),
        ("fused", 2),
    ]
    for r in rows:
        assert r["us_per_step"] > 0 and "error" not in r, r
    for r in rows[1:]:
        assert r["max_err_one_step"] < 1e-2 and r["flops_per_s"] > 0, r


def test_environment_steps_with_the_kernel():
    with jax.enable_x64(True):
        xla, fused = OctopusArm(), OctopusArm(physics="pallas")
        assert "physics='pallas'" in repr(fused)
        params = xla.default_params
        pos, vel, _ = (a[:2] for a in _states())

        def step(env):
            _, state = jax.vmap(env.reset_to, in_axes=(None, None, 0, 0))(
                params, np.array([8.0, 1.0]), pos, vel
            )
            return jax.jit(jax.vmap(env.step, in_axes=(None, 0, None, None)))(
                jax.random.key(0), state, 2, params
            )

        (obs, _, reward, *_), (obs_f, _, reward_f, *_) = step(xla), step(fused)
        np.testing.assert_allclose(obs_f, obs, atol=1e-10)
        np.testing.assert_allclose(reward_f, reward, atol=1e-10)
    with pytest.raises(ValueError, match="physics"):
        OctopusArm(physics="cuda")
