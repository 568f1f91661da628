"""The chunked replay kernels compile for an H100 without a GPU (deviceless).

As ``test_fused_replay_gpu_compile.py``: XLA:GPU's ahead-of-time compilation
for a CUDA target description runs Pallas's Triton lowering, Triton and
ptxas on this machine. For both presets' networks the compiled replay
loop's body is the four kernels of a replay step and the loop counter (no
copies of the carried state), and no kernel spills.
"""

import functools
import importlib.util
import pathlib
import sys

import jax
import jax.numpy as jnp
import pytest

from acerjax.acer import (
    AcerHParams,
    TransitionLayout,
    agent_init,
    canonicalize_hparams,
    make_acer_networks,
    make_policy,
)
from acerjax.acer.replay import ReplayBuffer
from acerjax.envs.base import BoxActions, DiscreteActions
from acerjax.kernels.replay_chunked import chunked_replay_loop, make_chunked_spec

EXPERIMENTS = pathlib.Path(__file__).resolve().parents[2] / "experiments"
_PLUGIN_MISSING = importlib.util.find_spec("jax_plugins.xla_cuda12") is None
TRITON = 'custom_call_target="__gpu$xla.gpu.triton"'


@pytest.fixture(autouse=True)
def _needs_cuda_plugin():
    if _PLUGIN_MISSING:
        pytest.fail("needs jax's CUDA plugin: pip install -e '.[gpu-compile]'")


def _experiments():
    sys.path.insert(0, str(EXPERIMENTS))
    try:
        import gpu_kernels
        import hlo_kernels
    finally:
        sys.path.remove(str(EXPERIMENTS))
    return gpu_kernels, hlo_kernels


@functools.cache
def _compile(obs, space, actor_hidden, critic_hidden, k_max, capacity, steps, learners):
    """``(ptxas report, optimized HLO)`` of the drop-in for ``learners`` learners."""
    gpu_kernels, _ = _experiments()
    device = gpu_kernels.target_device(str(gpu_kernels.H100))
    policy = make_policy(space)
    nets = make_acer_networks(
        obs,
        policy.output_size,
        actor_hidden=actor_hidden,
        critic_hidden=critic_hidden,
    )
    spec = make_chunked_spec(
        nets, policy, k_max=k_max, capacity=capacity, num_steps=steps
    )
    hp = canonicalize_hparams(AcerHParams(use_fixed_point=True))
    hps = jax.tree.map(lambda x: jnp.broadcast_to(x, (learners,)), hp)
    agents = jax.eval_shape(
        lambda k: jax.vmap(lambda k: agent_init(nets, k, hp))(
            jax.random.split(k, learners)
        ),
        jax.random.key(0),
    )
    discrete = isinstance(space, DiscreteActions)
    layout = TransitionLayout(obs, policy.action_shape(), discrete)

    def shape(s, dtype=jnp.int32):
        return jax.ShapeDtypeStruct(s, dtype)

    buffers = ReplayBuffer(
        data=shape((learners, capacity, layout.row_size), jnp.float32),
        position=shape((learners,)),
        size=shape((learners,)),
        layout=layout,
    )
    args = (agents, buffers, shape((learners, steps, 2), jnp.uint32))
    args += (shape((learners,)), hps)

    def loop(*a):
        return chunked_replay_loop(spec, nets, *a)

    with jax.default_device(device):  # jax ≥ 0.11 lowers for the default device
        return gpu_kernels.kernel_resources(jax.jit(loop), args, device)


# The presets' sizes (acerjax.acer.presets), 50 learners: octopus (12
# observations, 6 actions, 50/100 tanh units, K_max 41, N = 10⁴, 100
# replay steps) and the MJX half-cheetah (17, 6 dimensions, 160/160, 87,
# N = 10⁵, 30).
PRESETS = {
    "octopus": (12, DiscreteActions(6), 50, 100, 41, 10_000, 100, 50),
    "cheetah": (17, BoxActions(6, -1.0, 1.0), 160, 160, 87, 100_000, 30, 50),
}
KERNELS = ("actor_coefficients", "actor_step", "critic_coefficients", "critic_step")


@pytest.mark.parametrize("preset", sorted(PRESETS))
def test_replay_step_is_four_kernels_without_spills(preset):
    """The loop body: the four launches and the loop counter, no copies.

    ptxas (``sm_90a``) reports no spill stores in any of the kernels; the
    registers and shared memory per kernel are printed (``pytest -s``).
    """
    report, text = _compile(*PRESETS[preset])
    _, hlo_kernels = _experiments()
    counts = hlo_kernels.loop_body_kernels(text)
    listing = hlo_kernels.loop_body_listing(text)
    print(f"{preset} loop body: {sum(counts.values())} kernels {dict(counts)}")
    replay = {k: v for k, v in sorted(report.items()) if k.startswith("replay_")}
    for name, resources in replay.items():
        print(f"  {name}: {resources}")
    assert counts.get("custom-call") == 4, listing
    assert "copy" not in counts, listing
    assert sum(counts.values()) <= 5, listing
    # The four step kernels and the two launches before the loop.
    assert text.count(TRITON) == 6
    for name in KERNELS:
        assert 0 < report[f"replay_{name}"]["registers"] <= 255
    for name, resources in replay.items():
        assert resources["spill_store_bytes"] == 0, (name, resources)
