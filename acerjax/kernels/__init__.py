"""Pallas kernels: fused implementations of plain-JAX reference code.

Each kernel sits beside the reference it implements and is tested against it
(interpret mode on the CPU; a deviceless compile for the H100 target):

- :mod:`acerjax.kernels.octopus_step` — one octopus-arm control step (25 RK4
  substeps) for a batch of arms in one launch; reference
  :func:`acerjax.envs.octopus.physics_step`.
- :mod:`acerjax.kernels.paper_cheetah_step` — one control step of the paper's
  half-cheetah (the event-driven integrator and its chain solves) for a batch
  of environments in one launch, one program each; reference
  :func:`acerjax.envs.paper_cheetah.walker.control_step`.
- :mod:`acerjax.kernels.replay` — the ν(t) replay steps of one environment
  step for every learner in one launch; reference the learner's XLA replay
  loop (:func:`acerjax.acer.make_replay_step`).
- :mod:`acerjax.kernels.replay_chunked` — the same replay loop as four
  launches per replay step on a (learner, hidden chunk) grid, for networks
  of any width; same reference.

The fused replay is chosen with ``AcerConfig(replay_impl="pallas")``; its
entry points are also exported here. The modules are imported on demand, on
first attribute access (Pallas' import cost stays out of ``import acerjax``
and ``import acerjax.kernels``).
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "fused_replay": "acerjax.kernels.replay",
    "FusedReplaySpec": "acerjax.kernels.replay",
    "FusedState": "acerjax.kernels.replay",
    "fused_replay_loop": "acerjax.kernels.replay_layout",
    "fused_replay_one": "acerjax.kernels.replay_layout",
    "make_spec": "acerjax.kernels.replay_layout",
    "chunked_replay_loop": "acerjax.kernels.replay_chunked",
    "chunked_replay_one": "acerjax.kernels.replay_chunked",
    "make_chunked_spec": "acerjax.kernels.replay_chunked",
}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    # PEP 562: import the defining module only when a name is first used.
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'acerjax.kernels' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(list(globals()) + __all__)
