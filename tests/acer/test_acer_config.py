"""Configs: validation names the field; presets; sweep names; ν(t); auto-reset."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from toy_envs import CountingEnv, PointMass

from acerjax.acer import (
    AcerConfig,
    AcerHParams,
    LinearRamp,
    half_cheetah_preset,
    hparam_grid,
    octopus_preset,
    setting_name,
    setting_names,
    validate_hparams,
)
from acerjax.envs.wrappers import AutoResetWrapper
from acerjax.optim import FixedPointHyperParams

ENV = PointMass()


@pytest.mark.parametrize(
    "field, value",
    [
        ("actor_hidden", 0),
        ("critic_hidden", 2.5),
        ("buffer_size", 0),
        ("max_episodes", 0),
        ("comp_steps", -1),
        ("k_max", -3),
        ("activation", "relu"),
        ("k_tail", 0.0),
        ("intensity", 7),
        ("env", "octopus"),
        ("step_rule", "adam"),
    ],
)
def test_static_field_errors_name_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        AcerConfig(**{"env": ENV, field: value})


@pytest.mark.parametrize(
    "field, value",
    [
        ("gamma", 1.5),
        ("alpha", -0.1),
        ("rho", 1.0),
        ("b", 1.0),
        ("actor_step_size", 0.0),
        ("critic_step_size", float("nan")),
        ("sigma", 0.0),
        ("temperature", -1.0),
        ("use_fixed_point", 0.5),
    ],
)
def test_hparam_errors_name_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        AcerConfig(env=ENV, hparams=AcerHParams(**{field: value}))


@pytest.mark.parametrize(
    "field, changes, message",
    [
        ("actor_fixed_point", dict(alpha0=-1.0), "actor_fixed_point.alpha0"),
        ("critic_fixed_point", dict(alpha1=1.0), "critic_fixed_point.alpha1"),
        ("actor_fixed_point", dict(alpha2=0.0), "actor_fixed_point.alpha2"),
        ("critic_fixed_point", dict(n_min=1), "critic_fixed_point.n_min"),
        ("actor_fixed_point", dict(k0=1.5), "actor_fixed_point.k0"),
        ("actor_fixed_point", dict(kappa0=float("inf")), "kappa0 must be finite"),
        ("critic_fixed_point", dict(scaling="median"), "critic_fixed_point.scaling"),
    ],
)
def test_fixed_point_errors_name_the_module_and_field(field, changes, message):
    hp = AcerHParams()
    hp = hp.replace(**{field: getattr(hp, field).replace(**changes)})
    with pytest.raises(ValueError, match=message):
        AcerConfig(env=ENV, hparams=hp)


def test_batched_fixed_point_error_names_the_field():
    cfg = AcerConfig(env=ENV)
    hp = AcerHParams().replace(
        actor_fixed_point=FixedPointHyperParams(alpha0=jnp.array([0.2, -0.2]))
    )
    with pytest.raises(ValueError, match="actor_fixed_point.alpha0"):
        batch = jax.tree.map(lambda x: jnp.broadcast_to(x, (2,)), hp.coded())
        validate_hparams(cfg, batch)


def test_batched_hparam_error_and_shape_mismatch():
    cfg = AcerConfig(env=ENV)
    bad = AcerHParams(gamma=jnp.array([0.9, 1.2]), rho=jnp.array([0.8, 0.8]))
    with pytest.raises(ValueError, match="gamma"):
        validate_hparams(cfg, bad)
    with pytest.raises(ValueError, match="shapes"):
        validate_hparams(cfg, AcerHParams(gamma=jnp.array([0.9, 0.9])))


def test_k_max_is_checked_against_rho():
    # 0.9^42 ≈ 0.012 ≥ 1e-4: K_max = 41 (octopus) is too short for ρ = 0.9.
    with pytest.raises(ValueError, match="k_max"):
        AcerConfig(env=ENV, k_max=41, hparams=AcerHParams(rho=0.9))


def test_intensity_errors():
    with pytest.raises(ValueError, match="min_capacity"):
        LinearRamp(min_capacity=0)


def test_presets_match_the_paper():
    octo = octopus_preset(env=ENV)
    assert (octo.actor_hidden, octo.critic_hidden, octo.buffer_size) == (
        50,
        100,
        10_000,
    )
    assert octo.comp_steps == 100 and octo.intensity == LinearRamp(1000)
    assert float(octo.hparams.rho) ** (octo.k_max + 1) < 1e-4 <= 0.8**octo.k_max
    assert (
        float(octo.hparams.temperature) == 10.0
        and float(octo.hparams.penalty_bound) == 20
    )
    cheetah = half_cheetah_preset(env=PointMass(discrete=False))
    assert (cheetah.actor_hidden, cheetah.critic_hidden) == (160, 160)
    assert cheetah.buffer_size == 100_000 and cheetah.comp_steps == 30
    assert (
        float(cheetah.hparams.rho) ** (cheetah.k_max + 1) < 1e-4 <= 0.9**cheetah.k_max
    )
    # σ = 5 on ±30 and c = 1e-3 with bound 30, rescaled to actions in [−1, 1].
    assert float(cheetah.hparams.sigma) == pytest.approx(5 / 30)
    assert float(cheetah.hparams.penalty_coef) == pytest.approx(0.9)
    assert float(cheetah.hparams.penalty_bound) == 1.0


def test_sweep_names():
    hp, names = hparam_grid(AcerHParams(), [1e-2, 1e-3, 1e-4], num_seeds=2)
    assert names == [
        "fixed_point",
        "fixed_point",
        "const_1e-02",
        "const_1e-02",
        "const_1e-03",
        "const_1e-03",
        "const_1e-04",
        "const_1e-04",
    ]
    assert setting_names(hp) == names
    assert hp.use_fixed_point.dtype == jnp.bool_ and hp.gamma.shape == (8,)
    assert np.asarray(hp.actor_step_size)[2] == np.float32(1e-2)
    asym = AcerHParams(
        use_fixed_point=False, actor_step_size=1e-3, critic_step_size=1e-2
    )
    assert setting_name(asym) == "const_a1e-03_c1e-02"
    validate_hparams(AcerConfig(env=ENV), hp)


def test_linear_ramp_matches_the_formula():
    ramp = LinearRamp(min_capacity=1000)
    ts = np.array([0, 1, 9, 10, 11, 499, 500, 999, 1000, 5000])
    got = np.asarray(jax.vmap(lambda t: ramp(t, 100))(jnp.asarray(ts)))
    # ν(t) = ⌊comp_steps · min(1, t / min_capacity)⌋ (docs/algorithm.md §2), in
    # exact integers.
    want = [(100 * min(t, 1000)) // 1000 for t in ts]
    assert got.tolist() == want
    # min_capacity = 1: all comp_steps replays once the database holds a tuple.
    assert int(LinearRamp(1)(0, 7)) == 0 and int(LinearRamp(1)(5, 7)) == 7


@pytest.mark.parametrize("terminate", [True, False])
def test_auto_reset_keeps_true_next_state(terminate):
    env = AutoResetWrapper(CountingEnv(terminate=terminate))
    params = env.default_params
    obs, state = env.reset(jax.random.key(0), params)
    step = jax.jit(env.step)
    key = jax.random.key(1)
    episode_ids = [float(obs[0])]
    for t in range(7):
        key, key_step = jax.random.split(key)
        new_obs, state, reward, term, trunc, info = step(key_step, state, 0, params)
        true_next = np.asarray(info["next_obs"])
        assert true_next[1] == (t % 3) + 1  # time after the step, before any reset
        assert true_next[0] == episode_ids[-1]  # the episode that took the step
        assert float(reward) == (t % 3) + 1
        end = (t % 3) == 2
        assert bool(term) == (end and terminate) and bool(trunc) == (
            end and not terminate
        )
        if end:  # act next from the reset observation of a new episode
            assert float(new_obs[1]) == 0.0 and int(state.env_state.time) == 0
            assert float(new_obs[0]) != episode_ids[-1]
            episode_ids.append(float(new_obs[0]))
        else:
            np.testing.assert_array_equal(np.asarray(new_obs), true_next)
        assert bool(info["success"]) == end
