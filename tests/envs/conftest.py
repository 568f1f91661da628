"""Fixtures for the environment tests: the shared octopus golden trajectories."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest


def octopus_golden_dir() -> Path | None:
    """``reference/octopus`` under ``$ACERJAX_SHARED`` or ``<repo>/../shared``."""
    candidates = []
    if os.environ.get("ACERJAX_SHARED"):
        candidates.append(Path(os.environ["ACERJAX_SHARED"]) / "reference" / "octopus")
    candidates.append(
        Path(__file__).parents[2].parent / "shared" / "reference" / "octopus"
    )
    for path in candidates:
        if path.is_dir() and any(path.glob("*.npz")):
            return path
    return None


def golden_to_nodes(states: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Recorded ODE states ``[T, 82]`` → positions, velocities ``[T, 22, 2]``.

    Layout (README of the golden data): ``[0:2]`` base angle/rate (fixed at
    θ = π/2, so U0 = (0, 0.5), L0 = (0, −0.5) at rest), then U1…U10 and L1…L10
    as (x, y, vx, vy).
    """
    t = states.shape[0]
    upper = states[:, 2:42].reshape(t, 10, 4)
    lower = states[:, 42:82].reshape(t, 10, 4)
    base_u = np.zeros((t, 1, 4))
    base_u[:, 0, 1] = 0.5
    base_l = np.zeros((t, 1, 4))
    base_l[:, 0, 1] = -0.5
    nodes = np.concatenate([base_u, upper, base_l, lower], axis=1)
    return nodes[..., :2], nodes[..., 2:]


@pytest.fixture(scope="session")
def octopus_golden() -> dict[str, dict[str, np.ndarray]]:
    """All golden sequences: name → positions/velocities ``[201, 22, 2]``, actions."""
    path = octopus_golden_dir()
    if path is None:  # a missing reference must fail, not skip quietly
        pytest.fail("shared/reference/octopus not found: set ACERJAX_SHARED")
    out = {}
    for file in sorted(path.glob("*.npz")):
        data = np.load(file)
        positions, velocities = golden_to_nodes(data["states"])
        out[file.stem] = {
            "positions": positions,
            "velocities": velocities,
            "actions": data["actions"],
        }
    return out
