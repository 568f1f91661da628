"""Environments with the gymnax-style contract of :mod:`acerjax.envs.base`."""

from acerjax.envs.base import BoxActions, DiscreteActions, Environment

__all__ = ["BoxActions", "DiscreteActions", "Environment"]
