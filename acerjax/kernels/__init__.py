"""Pallas kernels: fused implementations of plain-JAX reference code.

Each kernel sits beside the reference it implements and is tested against it
(interpret mode on the CPU; a deviceless compile for the H100 target):

- :mod:`acerjax.kernels.octopus_step` — one octopus-arm control step (25 RK4
  substeps) for a batch of arms in one launch; reference
  :func:`acerjax.envs.octopus.physics_step`.
- :mod:`acerjax.kernels.replay` — the ν(t) replay steps of one environment
  step for every learner in one launch; reference the learner's XLA replay
  loop (:func:`acerjax.acer.make_replay_step`).

The modules are imported on demand (Pallas' import cost stays out of
``import acerjax``).
"""
