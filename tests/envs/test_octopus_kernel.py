"""The fused octopus control step (Pallas) against the XLA physics and the goldens.

Interpret mode runs the kernel on the CPU; the deviceless compile for an H100
checks what interpret mode cannot (Triton's lowering rules) and needs the CUDA
plugin of the installed jax (skipped without it).
"""

from __future__ import annotations

import functools
import importlib.util
import pathlib
import re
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
    surface (no buoyancy), arm 3 with a zero-length dorsal muscle."""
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
    """Max and median |error| of (positions, velocities) pairs."""
    pos_err = np.abs(np.asarray(got[0], np.float64) - np.asarray(want[0], np.float64))
    vel_err = np.abs(np.asarray(got[1], np.float64) - np.asarray(want[1], np.float64))
    return pos_err.max(), vel_err.max(), np.median(pos_err)


def test_one_control_step_matches_xla_physics_float64():
    with jax.enable_x64(True):
        params = OctopusArm().default_params
        pos, vel, act = _states()
        want = _xla_step(params, pos, vel, act)
        got = _fused_step(4)(params, pos, vel, act)
        assert got[0].dtype == got[1].dtype == np.float64
        # Measured 2e-13 (positions) and 1.4e-12 (velocities): float64 round-off
        # through 100 force evaluations; the repulsion sum is in another order.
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
    # Measured 2e-4 / 6e-4 max, 2e-7 median: float32 rounding amplified by the
    # square-root pressure law (as between the XLA CPU and GPU builds).
    pos_err, vel_err, median = _errors(got, want)
    assert pos_err < 2e-3, pos_err
    assert vel_err < 1e-2, vel_err
    assert median < 1e-5, median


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
    np.testing.assert_array_equal(single[0], flat[0][2])
    nested = jax.vmap(_fused_step(1), in_axes=(None, 0, 0, 0))(
        params, *(a.reshape((2, 2) + a.shape[1:]) for a in (pos, vel, act))
    )
    np.testing.assert_array_equal(np.asarray(nested[1]).reshape(4, 22, 2), flat[1])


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


# --- deviceless compile for the H100 (Triton lowering rules) ------------------

EXPERIMENTS = pathlib.Path(__file__).resolve().parents[2] / "experiments"


@pytest.mark.slow
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_compiles_for_h100_as_one_triton_kernel(dtype):
    if importlib.util.find_spec("jax_cuda12_plugin") is None:
        pytest.skip("needs jax-cuda12-plugin (pip install jax-cuda12-plugin)")
    sys.path.insert(0, str(EXPERIMENTS))
    try:
        import gpu_kernels
    finally:
        sys.path.remove(str(EXPERIMENTS))
    device = gpu_kernels.target_device(str(gpu_kernels.H100))
    with jax.enable_x64(dtype == np.float64), jax.default_device(device):
        params = OctopusArm().default_params
        step = functools.partial(octopus_step, params, interpret=False)
        fn = jax.jit(jax.vmap(step))
        inputs = [np.zeros(s, dtype) for s in ((64, 22, 2), (64, 22, 2), (64, 30))]
        # Raises if Triton cannot lower the kernel for the target.
        text = gpu_kernels.compiled_hlo(fn, inputs, device)
    assert len(re.findall(r'custom_call_target="__gpu\$xla\.gpu\.triton"', text)) == 1
    # Besides the kernel only the coefficient table (one fusion).
    assert len(re.findall(r"\bfusion\(", text)) <= 1, text
