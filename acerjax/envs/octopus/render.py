"""Drawings of the octopus arm like Fig. 4 of the paper: PNG frames and GIF rollouts.

Host-side only (NumPy, matplotlib, pillow through :mod:`acerjax.envs.figures`);
nothing here is traced by JAX. Compartments are drawn as polygons (the last
one highlighted), the goal as a point.
"""

from __future__ import annotations

import os
from collections.abc import Sequence

import numpy as np
from matplotlib.patches import Polygon

from acerjax.envs import figures
from acerjax.envs.octopus import constants

_LIMITS = ((-2.0, 12.0), (-7.0, 7.0))


def _draw(ax, positions: np.ndarray, goal: np.ndarray | None, title: str | None):
    positions = np.asarray(positions, dtype=np.float64)
    for k, verts in enumerate(constants.COMPARTMENTS):
        last = k == constants.N_COMPARTMENTS - 1
        ax.add_patch(
            Polygon(
                positions[verts],
                closed=True,
                facecolor="tab:orange" if last else "tab:blue",
                edgecolor="black",
                alpha=0.75 if last else 0.45,
                linewidth=1.0,
            )
        )
    ax.plot(*positions.T, "k.", markersize=3)
    base = positions[[constants.upper(0), constants.lower(0)]]
    ax.plot(*base.T, "k-", linewidth=4)  # the fixed base
    if goal is not None:
        ax.plot(*np.asarray(goal, dtype=np.float64), "r*", markersize=12)
    ax.set_xlim(*_LIMITS[0])
    ax.set_ylim(*_LIMITS[1])
    ax.set_aspect("equal")
    ax.grid(True, alpha=0.3)
    if title:
        ax.set_title(title)


def render_frame(
    positions, goal=None, *, title: str | None = None, size=(5.0, 5.0), dpi: int = 80
) -> np.ndarray:
    """The arm (``[22, 2]`` positions) and goal as an RGB image ``[H, W, 3]`` uint8."""
    return figures.render_rgb(
        lambda ax: _draw(ax, positions, goal, title), size=size, dpi=dpi
    )


def save_png(
    path: str | os.PathLike,
    positions,
    goal=None,
    *,
    title: str | None = None,
    size=(5.0, 5.0),
    dpi: int = 100,
) -> str:
    """Draw one arm state to a PNG file (like the paper's Fig. 4 panels).

    Args:
      path: output file.
      positions: ``[22, 2]`` node positions (e.g. ``state.positions``).
      goal: ``[2]`` goal point or None.

    Returns:
      ``str(path)``.
    """
    return figures.write_png(
        path, lambda ax: _draw(ax, positions, goal, title), size=size, dpi=dpi
    )


def save_gif(
    path: str | os.PathLike,
    positions,
    goal=None,
    *,
    fps: int = 10,
    stride: int = 1,
    titles: Sequence[str] | None = None,
    size=(4.0, 4.0),
    dpi: int = 60,
) -> str:
    """Draw a rollout (``[T, 22, 2]`` stacked positions) as an animated GIF.

    Args:
      path: output file.
      positions: ``[T, 22, 2]`` stacked node positions.
      goal: ``[2]`` (fixed) or ``[T, 2]`` goals, or None.
      fps: frames per second.
      stride: draw every ``stride``-th state.
      titles: optional per-state titles (``len == T``).

    Returns:
      ``str(path)``.
    """
    positions = np.asarray(positions)
    if positions.ndim != 3:
        raise ValueError(f"positions must be [T, 22, 2], got {positions.shape}")
    goals = None if goal is None else np.asarray(goal)
    if goals is not None and goals.ndim == 1:
        goals = np.broadcast_to(goals, (positions.shape[0], 2))
    frames = (
        render_frame(
            positions[t],
            None if goals is None else goals[t],
            title=titles[t] if titles is not None else f"step {t}",
            size=size,
            dpi=dpi,
        )
        for t in range(0, positions.shape[0], stride)
    )
    return figures.write_gif(path, frames, fps=fps)
