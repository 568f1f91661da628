"""The paper's half-cheetah: dotRL's planar walker (Wawrzyński 2009) in float64 JAX.

    import jax
    jax.config.update("jax_enable_x64", True)   # the simulator is float64
    from acerjax.envs import PaperHalfCheetah
    env = PaperHalfCheetah()                    # 500-step episodes, dotRL's settings
    params = env.default_params
    obs, state = env.reset(key, params)
    obs, state, reward, terminated, truncated, info = env.step(key, state, a, params)

The dynamics (contact and joint-limit events, the constraint solve, the control
law) are :mod:`~acerjax.envs.paper_cheetah.walker`; the 31 state variables
:mod:`~acerjax.envs.paper_cheetah.observation`; the reward
:mod:`~acerjax.envs.paper_cheetah.reward`. Drawing (matplotlib/pillow) lives in
:mod:`acerjax.envs.paper_cheetah.render` and is imported on demand.
"""

from acerjax.envs.paper_cheetah.env import (
    PaperCheetahParams,
    PaperCheetahState,
    PaperHalfCheetah,
    require_x64,
    validate_params,
)
from acerjax.envs.paper_cheetah.observation import (
    NAMES,
    raw_observation,
    standardize,
    state_ok,
)
from acerjax.envs.paper_cheetah.reward import (
    RewardParams,
    RewardTerms,
    reward_terms,
    soft_step,
)

__all__ = [
    "NAMES",
    "PaperCheetahParams",
    "PaperCheetahState",
    "PaperHalfCheetah",
    "RewardParams",
    "RewardTerms",
    "raw_observation",
    "require_x64",
    "reward_terms",
    "soft_step",
    "standardize",
    "state_ok",
    "validate_params",
]
