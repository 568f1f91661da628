"""Fixtures for the environment tests: the octopus golden trajectories."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

# Recorded from the original ICML 2006 simulator; see tests/data/octopus/README.md.
OCTOPUS_GOLDEN_DIR = Path(__file__).parents[1] / "data" / "octopus"


def golden_to_nodes(states: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Recorded ODE states ``[T, 82]`` → positions, velocities ``[T, 22, 2]``.

    Layout (tests/data/octopus/README.md): ``[0:2]`` base angle/rate (fixed at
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
    files = sorted(OCTOPUS_GOLDEN_DIR.glob("*.npz"))
    if not files:  # a missing reference must fail, not skip quietly
        pytest.fail(f"no golden trajectories in {OCTOPUS_GOLDEN_DIR}")
    out = {}
    for file in files:
        data = np.load(file)
        positions, velocities = golden_to_nodes(data["states"])
        out[file.stem] = {
            "positions": positions,
            "velocities": velocities,
            "actions": data["actions"],
        }
    return out
