"""The paper's presets: the half-cheetah's time scale sets env and budget."""

import pytest

from acerjax.acer import half_cheetah_preset
from acerjax.envs.cheetah import TIME_SCALES, HalfCheetah


@pytest.mark.parametrize(
    "name, frame_skip, max_steps, episodes",
    [("brax", 5, 1000, 350), ("paper", 2, 250, 3500)],
)
def test_time_scale_sets_the_env_and_the_episode_budget(
    name, frame_skip, max_steps, episodes
):
    config = half_cheetah_preset(time_scale=name)
    assert config.env.frame_skip == frame_skip
    assert config.env.default_params.max_steps == max_steps
    assert config.max_episodes == episodes == TIME_SCALES[name].episodes
    assert config.num_env_steps == max_steps * episodes
    # Section 6.2's learner whatever the time scale.
    assert (config.comp_steps, config.buffer_size) == (30, 100_000)
    assert (config.actor_hidden, config.critic_hidden, config.k_max) == (160, 160, 87)


def test_a_given_env_and_overrides_are_kept():
    env = HalfCheetah.from_time_scale("paper", backend="jax")
    config = half_cheetah_preset(env, time_scale="paper", comp_steps=5)
    assert config.env is env and config.comp_steps == 5
    assert config.num_env_steps == 875_000


def test_an_unknown_time_scale_is_refused():
    with pytest.raises(ValueError, match="time_scale must be one of"):
        half_cheetah_preset(time_scale="slow")
