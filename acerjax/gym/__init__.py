"""The acerjax environments in Gymnasium (optional extra ``[gymnasium]``).

Importing this package registers ``acerjax/OctopusArm-v0`` and
``acerjax/PaperHalfCheetah-v0`` (:mod:`acerjax.gym.envs`); Gymnasium 1.x loads
no plugins by itself, so import it first or name it in the id:
``gymnasium.make("acerjax.gym:acerjax/OctopusArm-v0")``. ``docs/gymnasium.md``.
"""

try:
    import gymnasium  # noqa: F401
except ImportError as e:  # pragma: no cover - depends on the install
    raise ImportError(
        "acerjax.gym needs the optional extra [gymnasium] (gymnasium is not "
        "installed): pip install 'acerjax[gymnasium]'"
    ) from e

from acerjax.gym.env import JaxEnv
from acerjax.gym.envs import (
    CHEETAH_ID,
    OCTOPUS_ID,
    OctopusArmEnv,
    OctopusArmVectorEnv,
    PaperHalfCheetahEnv,
    PaperHalfCheetahVectorEnv,
    register_envs,
)
from acerjax.gym.vector import JaxVectorEnv

register_envs()

__all__ = [
    "CHEETAH_ID",
    "OCTOPUS_ID",
    "JaxEnv",
    "JaxVectorEnv",
    "OctopusArmEnv",
    "OctopusArmVectorEnv",
    "PaperHalfCheetahEnv",
    "PaperHalfCheetahVectorEnv",
    "register_envs",
]
