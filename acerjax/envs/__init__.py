"""Environments with the gymnax-style contract of :mod:`acerjax.envs.base`."""

from acerjax.envs.base import BoxActions, DiscreteActions, Environment
from acerjax.envs.octopus import OctopusArm, OctopusParams, OctopusState
from acerjax.envs.paper_cheetah import (
    PaperCheetahParams,
    PaperCheetahState,
    PaperHalfCheetah,
)
from acerjax.envs.wrappers import AutoResetState, AutoResetWrapper

# The paper's half-cheetah (dotRL's simulator) needs no MuJoCo, only
# jax_enable_x64 when it is built. The MJX half-cheetah lives in
# ``acerjax.envs.cheetah`` and is not imported here: it needs the optional
# ``mjx`` extra, and importing it loads MuJoCo/MJX/Brax (seconds). Without
# the extra, importing it raises an ImportError that names
# ``pip install 'acerjax[mjx]'``.
__all__ = [
    "AutoResetState",
    "AutoResetWrapper",
    "BoxActions",
    "DiscreteActions",
    "Environment",
    "OctopusArm",
    "OctopusParams",
    "OctopusState",
    "PaperCheetahParams",
    "PaperCheetahState",
    "PaperHalfCheetah",
]
