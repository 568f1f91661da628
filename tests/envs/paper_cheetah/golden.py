"""The dotRL half-cheetah golden trajectories (tests/data/halfcheetah_dotrl).

Recorded from the original C# simulator; README.md there describes the
sequences and the 268-column ``internal`` rows. Shared by the physics and the
environment tests: ``from golden import load_sequence, SEQUENCES``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from functools import cache
from pathlib import Path

import numpy as np

GOLDEN_DIR = Path(__file__).parents[2] / "data" / "halfcheetah_dotrl"

SEQUENCES = (
    "zero_a",
    "zero_b",
    "smooth_a",
    "smooth_b",
    "random_s1",
    "random_s2",
    "bangbang_s1",
)


@dataclass(frozen=True)
class Sequence:
    """One recorded sequence (T = 500 control steps).

    Attributes:
      name: the file stem.
      obs: ``[T+1, 31]`` observations; row t+1 after ``actions[t]``.
      actions: ``[T, 6]``.
      rewards: ``[T]``.
      done: ``[T]`` bool.
      internal: ``[T+1, 268]`` simulator state rows (NaN = not set).
      internal_names: ``[268]`` column names of ``internal``.
      obs_names: ``[31]``.
      stats: this sequence's entry of ``sequences.json`` (counts, return).
    """

    name: str
    obs: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    done: np.ndarray
    internal: np.ndarray
    internal_names: tuple[str, ...]
    obs_names: tuple[str, ...]
    stats: dict

    def block(self, name: str) -> np.ndarray:
        """Columns of one ``internal`` block, ``[T+1, *shape]`` (layout.json)."""
        info = layout_blocks()[name]
        return self.internal[:, info["start"] : info["stop"]].reshape(
            -1, *info["shape"]
        )


@cache
def layout() -> dict:
    """``layout.json``: model constants, settings and the internal blocks."""
    return json.loads((GOLDEN_DIR / "layout.json").read_text())


@cache
def layout_blocks() -> dict[str, dict]:
    return {b["name"]: b for b in layout()["internal_blocks"]}


@cache
def sequence_stats() -> dict:
    return json.loads((GOLDEN_DIR / "sequences.json").read_text())


@cache
def load_sequence(name: str) -> Sequence:
    """Loads one ``<name>.npz``; a missing file fails (never skips)."""
    path = GOLDEN_DIR / f"{name}.npz"
    if not path.exists():
        raise FileNotFoundError(f"golden sequence missing: {path}")
    with np.load(path, allow_pickle=False) as data:
        return Sequence(
            name=name,
            obs=data["obs"],
            actions=data["actions"],
            rewards=data["rewards"],
            done=data["done"],
            internal=data["internal"],
            internal_names=tuple(str(n) for n in data["internal_names"]),
            obs_names=tuple(str(n) for n in data["obs_names"]),
            stats=sequence_stats()[name],
        )
