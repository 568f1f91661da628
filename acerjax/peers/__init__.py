"""Peer algorithms on our environments: brax's PPO and SAC on the MJX half-cheetah.

- :mod:`acerjax.peers.compat` — the ``jax.device_put_replicated`` shim brax
  0.14.2 needs on jax >= 0.10.
- :mod:`acerjax.peers.brax_agents` — hyperparameters (brax's published ones,
  with their source), the environment, and :func:`run_peer`.
- :mod:`acerjax.peers.results` — curves CSV, summary JSON, comparison figure.

Importing this package loads brax's training code (not MuJoCo: the
environment is built on demand by :func:`brax_cheetah`). It needs the optional
``mjx`` extra (``pip install 'acerjax[mjx]'``); without it the import raises an
``ImportError`` that says so.
"""

from acerjax.peers.brax_agents import (
    METHODS,
    PUBLISHED,
    SOURCES,
    TINY,
    BraxHalfCheetah,
    BudgetReached,
    EvalPoint,
    EvalRecorder,
    PeerRun,
    brax_cheetah,
    env_settings,
    peer_hyperparameters,
    run_peer,
)
from acerjax.peers.compat import (
    device_put_replicated,
    install_device_put_replicated,
    shim_in_use,
)
from acerjax.peers.results import (
    CSV_COLUMNS,
    describe,
    device_record,
    merge_curves_csv,
    merge_summary,
    plot_peer_curves,
    read_ours,
    read_peer_curves,
    run_record,
    save_figure,
)

__all__ = [
    "CSV_COLUMNS",
    "METHODS",
    "PUBLISHED",
    "SOURCES",
    "TINY",
    "BraxHalfCheetah",
    "BudgetReached",
    "EvalPoint",
    "EvalRecorder",
    "PeerRun",
    "brax_cheetah",
    "describe",
    "device_put_replicated",
    "device_record",
    "env_settings",
    "install_device_put_replicated",
    "merge_curves_csv",
    "merge_summary",
    "peer_hyperparameters",
    "plot_peer_curves",
    "read_ours",
    "read_peer_curves",
    "run_peer",
    "run_record",
    "save_figure",
    "shim_in_use",
]
