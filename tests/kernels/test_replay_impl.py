"""``AcerConfig(replay_impl="pallas")``: make_train through the fused kernel.

Two learners (fixed point and constant step-sizes) of the toy point-mass
task train for a few dozen environment steps with the XLA replay loop and
with the fused kernel (Pallas interpret mode on the CPU), from the same key.

What must agree: the kernel differs from the XLA loop by float32 round-off
only (tests/kernels/test_fused_replay.py bounds one launch by
5e-6 (1 + |reference|)). The toy task is not chaotic over this horizon and
its actions are discrete draws, so a few-ulp difference in θ does not change
a sampled action: the trajectories are the same, episode lengths, counts and
successes are equal, returns and step-sizes agree to 1e-5 (1 + |x|), and the
final parameters to 1e-4 (1 + |x|): round-off compounding through the
fixed-point method's divisions over ~150 replay steps; the largest scaled
difference measured on the CPU was 1e-5 (critic), 7e-6 (actor).
"""

import os
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from acerjax.acer import AcerConfig, AcerHParams, make_train
from acerjax.acer.intensity import LinearRamp
from acerjax.acer.step_rules import OptaxMixtureRule, OptaxRule
from acerjax.optim import FixedPointHyperParams

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "acer"))
from toy_envs import PointMass, PointParams  # noqa: E402


class ShortPointMass(PointMass):
    """Episodes truncated after 12 steps, so a short run finishes several."""

    @property
    def default_params(self) -> PointParams:
        return PointParams(max_steps=12, step_size=0.2)


def _config(**changes) -> AcerConfig:
    fields = dict(
        env=ShortPointMass(discrete=True),
        hparams=AcerHParams(rho=0.5, temperature=1.0),
        actor_hidden=5,
        critic_hidden=6,
        buffer_size=32,
        k_max=6,
        k_tail=0.01,
        comp_steps=4,
        intensity=LinearRamp(min_capacity=8),
        max_episodes=8,
        num_env_steps=48,
    )
    fields.update(changes)
    return AcerConfig(**fields)


def _batch() -> AcerHParams:
    base = jax.tree.map(lambda x: jnp.stack([x, x]), _config().hparams.coded())
    return base.replace(
        use_fixed_point=jnp.array([True, False]),
        actor_step_size=jnp.array([1e-2, 5e-2]),
        critic_step_size=jnp.array([1e-2, 5e-2]),
    )


def _train(replay_impl: str):
    train = make_train(_config(replay_impl=replay_impl))
    keys = jax.random.split(jax.random.key(3), 2)
    run = jax.jit(jax.vmap(train, axis_name="learners"))
    return jax.device_get(run(keys, _batch()))


def test_pallas_replay_trains_as_the_xla_replay():
    state_x, metrics_x = _train("xla")
    state_p, metrics_p = _train("pallas")
    count = metrics_x["episode/count"]
    assert count.tolist() == metrics_p["episode/count"].tolist()
    assert count.min() >= 3  # several finished episodes to compare
    assert not metrics_x["fault/flag"].any() and not metrics_p["fault/flag"].any()
    for name in ("episode/length", "episode/success", "train/env_steps"):
        np.testing.assert_array_equal(metrics_p[name], metrics_x[name], err_msg=name)
    for name in ("episode/return", "episode/actor_step_size", "train/actor_step_size"):
        np.testing.assert_allclose(
            metrics_p[name], metrics_x[name], rtol=1e-5, atol=1e-5, err_msg=name
        )
    # Both paths moved the parameters alike (measured: 1e-5 (1 + |x|) at most).
    for name in ("actor_params", "critic_params"):
        x, p = getattr(state_x.agent, name), getattr(state_p.agent, name)
        assert np.max(np.abs(p - x) / (1 + np.abs(x))) <= 1e-4, name
    # ... and replay really ran: the parameters moved from their initial values.
    init = jax.device_get(
        jax.vmap(make_train(_config(num_env_steps=0)))(
            jax.random.split(jax.random.key(3), 2), _batch()
        )[0]
    )
    assert np.max(np.abs(state_x.agent.actor_params - init.agent.actor_params)) > 1e-3


def test_replay_impl_default_is_the_measured_fastest():
    from acerjax.acer.config import default_replay_impl

    config = _config()
    assert config.replay_impl == "auto"
    assert config.effective_replay_impl == "xla"  # this CPU: interpret mode is slow
    assert default_replay_impl(config, "cpu") == "xla"
    assert default_replay_impl(config, "gpu") == "pallas"  # small nets: fused won
    wide = _config(actor_hidden=160, critic_hidden=160)
    assert default_replay_impl(wide, "gpu") == "xla"  # XLA won for 160 units
    adam = _config(step_rule=OptaxRule("adam"))
    assert default_replay_impl(adam, "gpu") == "xla"  # the kernel has no optax


def test_pallas_is_not_offered_where_it_lost():
    with pytest.raises(ValueError, match="at most 128 units"):
        _config(replay_impl="pallas", actor_hidden=160, critic_hidden=160)


def test_unknown_replay_impl_names_the_field():
    with pytest.raises(ValueError, match="replay_impl must be one of"):
        _config(replay_impl="triton")


@pytest.mark.parametrize(
    "rule", [OptaxRule("adam"), OptaxMixtureRule(("adam", "dog"))], ids=repr
)
def test_pallas_refuses_optax_step_rules(rule):
    with pytest.raises(ValueError, match="replay_impl='pallas' supports only"):
        _config(replay_impl="pallas", step_rule=rule)
    assert _config(step_rule=rule).effective_replay_impl == "xla"  # XLA takes it


def test_pallas_takes_different_fixed_point_options_per_network():
    # The options are per-learner codes in the kernel: any mix is accepted
    # (tests/kernels/test_fused_replay.py checks the arithmetic).
    hparams = AcerHParams(
        rho=0.5, critic_fixed_point=FixedPointHyperParams(alpha0=0.3, scaling="decay")
    )
    assert _config(replay_impl="pallas", hparams=hparams).replay_impl == "pallas"


def test_kernel_exports_are_lazy():
    # `import acerjax` (and `import acerjax.kernels`) must not pay for Pallas.
    code = (
        "import sys, acerjax, acerjax.kernels as k\n"
        "assert 'jax.experimental.pallas' not in sys.modules\n"
        "assert 'acerjax.kernels.replay' not in sys.modules\n"
        "from acerjax.kernels import fused_replay_one, make_spec, FusedState\n"
        "from acerjax.kernels.replay_layout import fused_replay_one as f\n"
        "assert fused_replay_one is f and 'acerjax.kernels.replay' in sys.modules\n"
    )
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    subprocess.run([sys.executable, "-c", code], check=True, env=env)
