"""acerjax: actor–critic with experience replay and fixed-point step-sizes in JAX.

Wawrzyński & Tanwani, "Autonomous reinforcement learning with experience
replay", Neural Networks 41 (2013). The sub-packages:

- :mod:`acerjax.optim` — the fixed-point step-size method (Optax transform).
- :mod:`acerjax.acer` — the learner (``make_learner``, ``make_train``, presets).
- :mod:`acerjax.envs` — environments (octopus arm; MJX half-cheetah in
  :mod:`acerjax.envs.cheetah`, imported on demand: it loads MuJoCo).
- :mod:`acerjax.experiment` — chunked, checkpointed sweeps.
- :mod:`acerjax.analysis` — learning curves and paper-style figures.
"""

from acerjax.acer import (
    AcerConfig,
    AcerHParams,
    half_cheetah_preset,
    hparam_grid,
    make_learner,
    make_train,
    octopus_preset,
    randomized_truncated_coefficient,
)
from acerjax.optim import FixedPointState, fixed_point

__all__ = [
    "AcerConfig",
    "AcerHParams",
    "FixedPointState",
    "fixed_point",
    "half_cheetah_preset",
    "hparam_grid",
    "make_learner",
    "make_train",
    "octopus_preset",
    "randomized_truncated_coefficient",
]
__version__ = "0.1.0"
