"""Octopus-arm benchmark (ICML'06 simulator, dotRL point task) in pure JAX.

    from acerjax.envs.octopus import OctopusArm, physics_step
    env = OctopusArm()                      # discrete P2 actions, paper observation
    params = env.default_params
    obs, state = env.reset(key, params)
    obs, state, reward, terminated, truncated, info = env.step(key, state, a, params)
    positions, velocities = physics_step(params, positions, velocities, activations)

Drawing (matplotlib/pillow) lives in :mod:`acerjax.envs.octopus.render` and is
imported on demand.
"""

from acerjax.envs.octopus import constants
from acerjax.envs.octopus.env import OctopusArm, StartTable
from acerjax.envs.octopus.observation import observe
from acerjax.envs.octopus.physics import compartment_areas, physics_step
from acerjax.envs.octopus.structs import OctopusParams, OctopusState, validate_params
from acerjax.envs.octopus.task import tip_distance, tip_point, touches

__all__ = [
    "OctopusArm",
    "OctopusParams",
    "OctopusState",
    "StartTable",
    "compartment_areas",
    "constants",
    "observe",
    "physics_step",
    "tip_distance",
    "tip_point",
    "touches",
    "validate_params",
]
