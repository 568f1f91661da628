"""The half-cheetah's fused control step compiles for an H100 without a GPU.

Interpret mode (tests/envs/paper_cheetah/test_kernel.py) cannot see Triton's
lowering rules (power-of-two shapes, no slicing of loaded values, selects
between constants, what a ``cond`` branch may return); XLA:GPU's deviceless
compilation for a CUDA target description runs Pallas's Triton lowering,
Triton and ptxas on this machine (about 25 s on a 2-core CPU, one compile
for the module). Needs the CUDA plugin of the installed jax
(``pip install -e '.[gpu-compile]'``): a missing plugin fails, never skips.
"""

from __future__ import annotations

import functools
import importlib.util
import pathlib
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from acerjax.envs.paper_cheetah import model, walker
from acerjax.kernels import paper_cheetah_step

EXPERIMENTS = pathlib.Path(__file__).resolve().parents[2] / "experiments"
H100 = EXPERIMENTS / "gpu_targets" / "h100_sxm.txtpb"
BATCH = 8
KERNEL = "paper_cheetah_control_step"
# ptxas (sm_90a), counted 2026-12-21: 255 registers, 8 bytes of spill
# stores (8 of loads), 8-byte stack frame, at num_warps=1. The chain solve's
# live coefficients fill the register file; the bound catches growth.
MAX_SPILL_STORE_BYTES = 512

_PLUGIN_MISSING = importlib.util.find_spec("jax_plugins.xla_cuda12") is None


@pytest.fixture(autouse=True)
def _needs_cuda_plugin():
    if _PLUGIN_MISSING:
        pytest.fail("needs jax's CUDA plugin: pip install -e '.[gpu-compile]'")


def _gpu_kernels():
    sys.path.insert(0, str(EXPERIMENTS))
    try:
        import gpu_kernels
    finally:
        sys.path.remove(str(EXPERIMENTS))
    return gpu_kernels


@functools.cache
def _compile():
    """``(ptxas report, optimized HLO)`` of a vmapped control step (once)."""
    gpu_kernels = _gpu_kernels()
    device = gpu_kernels.target_device(str(H100))
    with jax.enable_x64(True):
        # Inputs built before the target device is the default (it runs nothing).
        control = walker.ControlParams(max_taus=np.asarray(model.MAX_TAUS))
        states = jax.tree.map(lambda x: jnp.stack([x] * BATCH), walker.start_state())
        actions = jnp.zeros((BATCH, 6))

        def step(state, action):
            return paper_cheetah_step.control_step(
                state, action, control, interpret=False
            )

        with jax.default_device(device):  # jax ≥ 0.11 lowers for the default device
            return gpu_kernels.kernel_resources(
                jax.jit(jax.vmap(step)), (states, actions), device
            )


def test_one_triton_kernel_per_control_step():
    report, text = _compile()
    print(f"{KERNEL}: {report[KERNEL]}")  # pytest -s shows it
    # The whole control step of the batch is one launch, one program per
    # environment; the rest are the packing fusions around it.
    assert text.count('custom_call_target="__gpu$xla.gpu.triton"') == 1
    assert f"grid_x = {BATCH}" in text
    kernel = report[KERNEL]
    assert 0 < kernel["registers"] <= 255
    assert kernel["spill_store_bytes"] <= MAX_SPILL_STORE_BYTES, kernel
