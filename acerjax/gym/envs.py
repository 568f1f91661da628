"""The two acerjax environments registered in Gymnasium.

    import acerjax.gym  # registers them (or: gymnasium.make("acerjax.gym:..."))
    env = gymnasium.make("acerjax/OctopusArm-v0", render_mode="rgb_array")
    envs = gymnasium.make_vec("acerjax/OctopusArm-v0", num_envs=64,
                              vectorization_mode="vector_entry_point")

``acerjax/OctopusArm-v0`` is :class:`~acerjax.envs.OctopusArm` (keyword
arguments ``actions``, ``observation``, ``params``);
``acerjax/PaperHalfCheetah-v0`` is :class:`~acerjax.envs.PaperHalfCheetah`
(``max_steps``, ``params``), run in float64.
"""

from __future__ import annotations

from typing import Any

import gymnasium

from acerjax.gym.env import JaxEnv, scope
from acerjax.gym.vector import JaxVectorEnv

OCTOPUS_ID = "acerjax/OctopusArm-v0"
CHEETAH_ID = "acerjax/PaperHalfCheetah-v0"


def _octopus(actions: str = "discrete", observation: str = "paper"):
    from acerjax.envs.octopus import OctopusArm
    from acerjax.envs.octopus.render import render_frame

    env = OctopusArm(actions=actions, observation=observation)
    return env, lambda state: render_frame(state.positions, state.goal), False


def _cheetah(max_steps: int = 500):
    from acerjax.envs.paper_cheetah import PaperHalfCheetah
    from acerjax.envs.paper_cheetah.render import render_frame

    with scope(True):
        env = PaperHalfCheetah(max_steps=max_steps)
    frame = lambda state: render_frame(state.walker.pos, state.walker.is_standing)
    return env, frame, True


class OctopusArmEnv(JaxEnv):
    """``acerjax/OctopusArm-v0``: the octopus arm of the paper (§6.1)."""

    def __init__(self, render_mode: str | None = None, params: Any = None, **kwargs):
        env, frame, x64 = _octopus(**kwargs)
        super().__init__(env, params, render_mode=render_mode, frame=frame, x64=x64)


class PaperHalfCheetahEnv(JaxEnv):
    """``acerjax/PaperHalfCheetah-v0``: dotRL's half-cheetah (§6.2), float64."""

    def __init__(self, render_mode: str | None = None, params: Any = None, **kwargs):
        env, frame, x64 = _cheetah(**kwargs)
        super().__init__(env, params, render_mode=render_mode, frame=frame, x64=x64)


class OctopusArmVectorEnv(JaxVectorEnv):
    """A batch of ``acerjax/OctopusArm-v0`` stepped by one jitted call."""

    def __init__(
        self, num_envs: int, render_mode: str | None = None, params: Any = None, **kw
    ):
        env, frame, x64 = _octopus(**kw)
        super().__init__(
            env, num_envs, params, render_mode=render_mode, frame=frame, x64=x64
        )


class PaperHalfCheetahVectorEnv(JaxVectorEnv):
    """A batch of ``acerjax/PaperHalfCheetah-v0`` stepped by one jitted call."""

    def __init__(
        self, num_envs: int, render_mode: str | None = None, params: Any = None, **kw
    ):
        env, frame, x64 = _cheetah(**kw)
        super().__init__(
            env, num_envs, params, render_mode=render_mode, frame=frame, x64=x64
        )


def register_envs() -> None:
    """Registers both environments (again: a no-op)."""
    for env_id, name in ((OCTOPUS_ID, "OctopusArm"), (CHEETAH_ID, "PaperHalfCheetah")):
        if env_id in gymnasium.registry:
            continue
        gymnasium.register(
            env_id,
            entry_point=f"acerjax.gym.envs:{name}Env",
            vector_entry_point=f"acerjax.gym.envs:{name}VectorEnv",
            # The environments cut their episodes themselves (truncated).
            max_episode_steps=None,
            disable_env_checker=False,
        )
