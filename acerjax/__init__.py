"""acerjax: actor–critic with experience replay and fixed-point step-sizes in JAX.

Wawrzyński & Tanwani, "Autonomous reinforcement learning with experience
replay", Neural Networks 41 (2013). The sub-packages:

- :mod:`acerjax.optim` — the fixed-point step-size method (Optax transform).
- :mod:`acerjax.acer` — the learner (``make_learner``, ``make_train``, presets).
- :mod:`acerjax.envs` — environments (octopus arm; MJX half-cheetah in
  :mod:`acerjax.envs.cheetah`, imported on demand).
- :mod:`acerjax.peers` — Brax's PPO and SAC on the half-cheetah.
- :mod:`acerjax.experiment` — chunked, checkpointed sweeps.
- :mod:`acerjax.analysis` — learning curves and paper-style figures.

The half-cheetah and the peers need the optional ``mjx`` extra
(``pip install 'acerjax[mjx]'``: MuJoCo, MJX, Brax); everything else works
with the core install.
"""

import os

# The test extra installs jax's CUDA plugin for the deviceless H100 compiles.
# On a machine without an NVIDIA driver its start-up check of the CUDA
# libraries fails on every run, printing a traceback ("Jax plugin
# configuration error ... Unable to load CUDA") before JAX uses the CPU
# anyway. Without a driver there is nothing to check; compiling for a CUDA
# target needs no CUDA libraries. With a driver the check stays.
if not os.path.exists("/proc/driver/nvidia"):
    os.environ.setdefault("JAX_SKIP_CUDA_CONSTRAINTS_CHECK", "1")

from acerjax.acer import (  # noqa: E402
    AcerConfig,
    AcerHParams,
    half_cheetah_preset,
    hparam_grid,
    make_learner,
    make_train,
    octopus_preset,
    paper_half_cheetah_preset,
    randomized_truncated_coefficient,
)
from acerjax.optim import (  # noqa: E402
    FixedPointState,
    anchor_params,
    chain_at_anchor,
    fixed_point,
    fixed_point_states,
    nnx_value_and_grads_at_anchor,
    value_and_grads_at_anchor,
)

__all__ = [
    "AcerConfig",
    "AcerHParams",
    "FixedPointState",
    "anchor_params",
    "chain_at_anchor",
    "fixed_point",
    "fixed_point_states",
    "half_cheetah_preset",
    "hparam_grid",
    "make_learner",
    "make_train",
    "nnx_value_and_grads_at_anchor",
    "octopus_preset",
    "paper_half_cheetah_preset",
    "randomized_truncated_coefficient",
    "value_and_grads_at_anchor",
]
__version__ = "0.1.0"
