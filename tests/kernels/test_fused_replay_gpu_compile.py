"""The fused replay kernel compiles for an H100 without a GPU (deviceless).

Interpret mode cannot see Triton's lowering rules (power-of-two shapes, no
slicing of loaded values, dtypes of selects); XLA:GPU's ahead-of-time
compilation for a CUDA target description runs Pallas's Triton lowering,
Triton and ptxas on this machine. Needs the CUDA plugin of the installed jax
(``pip install "jax-cuda12-plugin==$(jax version)" nvidia-cuda-nvcc-cu12``);
skipped only where it is absent.
"""

import functools
import importlib.util
import pathlib
import re
import sys

import jax
import jax.numpy as jnp
import pytest

from acerjax.kernels import replay_math as rm
from acerjax.kernels.replay import (
    NUM_HYPER_SLOTS,
    NUM_SCALAR_SLOTS,
    FusedReplaySpec,
    FusedState,
    fused_replay,
)

H100 = (
    pathlib.Path(__file__).resolve().parents[2]
    / "experiments"
    / "gpu_targets"
    / "h100_sxm.txtpb"
)

# The plugin comes with the test extra (``acerjax[gpu-compile]``): a missing
# plugin fails here rather than skipping the only check Triton's rules get.
_PLUGIN_MISSING = importlib.util.find_spec("jax_plugins.xla_cuda12") is None


@pytest.fixture(autouse=True)
def _needs_cuda_plugin():
    if _PLUGIN_MISSING:
        pytest.fail("needs jax's CUDA plugin: pip install -e '.[gpu-compile]'")


def _h100():
    return _gpu_kernels().target_device(str(H100))


def _gpu_kernels():
    sys.path.insert(0, str(H100.parents[1]))  # experiments/
    try:
        import gpu_kernels
    finally:
        sys.path.remove(str(H100.parents[1]))
    return gpu_kernels


def _call_and_args(spec: FusedReplaySpec, learners: int, device):
    sharding = jax.sharding.SingleDeviceSharding(device)

    def shape(s, dtype=jnp.float32):
        return jax.ShapeDtypeStruct(s, dtype, sharding=sharding)

    actor, critic = spec.tile_shapes()
    state = FusedState(
        rm.Perceptron(*(shape((learners, 4, *s)) for s in actor)),
        rm.Perceptron(*(shape((learners, 4, *s)) for s in critic)),
        shape((learners, 2, NUM_SCALAR_SLOTS)),
    )
    steps = (learners, spec.num_steps)
    args = (
        state,
        shape((learners, spec.capacity, spec.row_size)),
        shape((learners, 4), jnp.int32),
        shape(steps, jnp.int32),
        shape(steps, jnp.int32),
        shape((learners, NUM_HYPER_SLOTS)),
    )
    # The state is donated, as a learner carrying it would: outputs alias it.
    return jax.jit(lambda *a: fused_replay(spec, *a), donate_argnums=0), args


OCTOPUS = FusedReplaySpec(12, 6, True, 50, 100, "tanh", 41, 10_000, 100)
GAUSSIAN = FusedReplaySpec(5, 3, False, 9, 12, "logistic", 20, 500, 8)


@functools.cache
def _compile(spec: FusedReplaySpec):
    """``(ptxas report, optimized HLO)`` of the kernel for 3 learners (once)."""
    gpu_kernels, device = _gpu_kernels(), _h100()
    call, args = _call_and_args(spec, 3, device)
    with jax.default_device(device):  # jax ≥ 0.11 lowers for the default device
        return gpu_kernels.kernel_resources(call, args, device)


@pytest.mark.parametrize(
    "spec",
    [
        # Octopus sizes, softmax actor (Triton and ptxas take ~1 minute).
        pytest.param(OCTOPUS, marks=pytest.mark.slow),
        # Small Gaussian learner with the logistic unit (the other branches).
        GAUSSIAN,
    ],
    ids=["octopus", "gaussian"],
)
def test_one_triton_kernel_no_copies(spec):
    _, text = _compile(spec)
    assert text.count('custom_call_target="__gpu$xla.gpu.triton"') == 1
    assert "grid_x = 3" in text  # one program per learner
    # Donated and aliased: no copy of the state around the kernel.
    assert not re.search(r"= \S+ copy\(", text)


@pytest.mark.slow
def test_octopus_kernel_resources():
    """ptxas (sm_90a) on the PTX XLA generates, for the preset the kernel serves.

    The learner's tiles are the loop carry: 255 registers and a small spill
    (1.8 KB of stores, counted 2026-12-18) for the octopus's perceptrons. The
    bound catches growth; wider networks are not offered the kernel
    (``AcerConfig``: ``FUSED_MAX_HIDDEN``), since their carry spills tens of
    KB and XLA replays them faster.
    """
    report, _ = _compile(OCTOPUS)
    print(f"octopus fused_replay: {report['fused_replay']}")  # pytest -s shows it
    kernel = report["fused_replay"]
    assert 0 < kernel["registers"] <= 255
    assert kernel["spill_store_bytes"] <= 2048
    assert kernel["smem_bytes"] >= 0
