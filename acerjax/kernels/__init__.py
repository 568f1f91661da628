"""Pallas kernels: fused implementations of plain-JAX reference code.

Each kernel sits beside the reference it implements and is tested against it
(interpret mode on the CPU; a deviceless compile for the GPU target):

- :mod:`acerjax.kernels.octopus_step` — one octopus-arm control step (25 RK4
  substeps) for a batch of arms in one launch; reference
  :func:`acerjax.envs.octopus.physics_step`.
"""
