"""Drawings of the paper's half-cheetah like Fig. 10: PNG frames and GIF rollouts.

Host-side only (NumPy, matplotlib, pillow through :mod:`acerjax.envs.figures`);
nothing here is traced by JAX. The 9 links are drawn as lines (the trunk,
link 3, thicker), the 10 joints as points (the paws 0 and 9 larger, joints
standing on the ground red) and the ground as a line with a tick every
0.5 m. The view follows the trunk: the ticks show the motion, and since
the −5 m shift of the environment is a whole number of ticks, a rollout
across it looks seamless.

    from acerjax.envs.paper_cheetah.render import save_gif, save_png
    save_png("start.png", state.walker.pos, state.walker.is_standing)
    save_gif("run.gif", positions, standing)   # [T, 10, 2], [T, 10]
"""

from __future__ import annotations

import os
from collections.abc import Sequence

import numpy as np

from acerjax.envs import figures

N_JOINTS = 10
_TRUNK_LINK = 3
_PAWS = (0, 9)
_HALF_WIDTH = 1.6  # m left and right of the trunk's centre
_Y_RANGE = (-0.15, 1.45)
_TICK = 0.5  # m between ground ticks (the 5 m shift is 10 of them)


def _check(positions: np.ndarray, ndim: int) -> np.ndarray:
    positions = np.asarray(positions, dtype=np.float64)
    shape = (N_JOINTS, 2) if ndim == 2 else ("T", N_JOINTS, 2)
    if positions.ndim != ndim or positions.shape[-2:] != (N_JOINTS, 2):
        raise ValueError(f"positions must be {list(shape)}, got {positions.shape}")
    return positions


def _draw(ax, positions: np.ndarray, standing, title: str | None):
    centre = 0.5 * (positions[3, 0] + positions[4, 0])
    left, right = centre - _HALF_WIDTH, centre + _HALF_WIDTH
    ax.axhspan(_Y_RANGE[0], 0.0, color="0.85", zorder=0)
    ax.axhline(0.0, color="0.3", linewidth=1.5, zorder=1)
    ticks = np.arange(np.floor(left / _TICK), np.ceil(right / _TICK) + 1) * _TICK
    ax.vlines(ticks, -0.05, 0.0, color="0.3", linewidth=1.0, zorder=1)
    for k in range(N_JOINTS - 1):
        ax.plot(
            positions[k : k + 2, 0],
            positions[k : k + 2, 1],
            color="tab:brown" if k == _TRUNK_LINK else "tab:blue",
            linewidth=5.0 if k == _TRUNK_LINK else 2.5,
            solid_capstyle="round",
            zorder=2,
        )
    standing = (
        np.zeros(N_JOINTS, bool) if standing is None else np.asarray(standing, bool)
    )
    sizes = np.where(np.isin(np.arange(N_JOINTS), _PAWS), 60.0, 20.0)
    colours = np.where(standing, "tab:red", "black")
    ax.scatter(*positions.T, s=sizes, c=list(colours), zorder=3)
    ax.set_xlim(left, right)
    ax.set_ylim(*_Y_RANGE)
    ax.set_aspect("equal")
    ax.set_xticks([])  # world x jumps at each shift; the ground ticks carry it
    ax.set_yticks([0.0, 0.5, 1.0])
    ax.grid(True, axis="y", alpha=0.2)
    if title:
        ax.set_title(title)


def render_frame(
    positions,
    is_standing=None,
    *,
    title: str | None = None,
    size=(6.0, 3.0),
    dpi: int = 80,
) -> np.ndarray:
    """The walker (``[10, 2]`` joint positions) as an RGB image ``[H, W, 3]`` uint8.

    Args:
      positions: ``[10, 2]`` joint positions (``state.walker.pos``).
      is_standing: ``[10]`` bool, joints pinned to the ground (drawn red), or None.
      title: the axes' title.
    """
    positions = _check(positions, 2)
    return figures.render_rgb(
        lambda ax: _draw(ax, positions, is_standing, title), size=size, dpi=dpi
    )


def save_png(
    path: str | os.PathLike,
    positions,
    is_standing=None,
    *,
    title: str | None = None,
    size=(6.0, 3.0),
    dpi: int = 100,
) -> str:
    """Draw one walker state to a PNG file (like a panel of the paper's Fig. 10).

    Args:
      path: output file.
      positions: ``[10, 2]`` joint positions.
      is_standing: ``[10]`` bool or None.

    Returns:
      ``str(path)``.
    """
    positions = _check(positions, 2)
    return figures.write_png(
        path, lambda ax: _draw(ax, positions, is_standing, title), size=size, dpi=dpi
    )


def save_gif(
    path: str | os.PathLike,
    positions,
    is_standing=None,
    *,
    fps: int = 25,
    stride: int = 2,
    titles: Sequence[str] | None = None,
    size=(5.0, 2.5),
    dpi: int = 60,
) -> str:
    """Draw a rollout (``[T, 10, 2]`` stacked positions) as an animated GIF.

    Args:
      path: output file.
      positions: ``[T, 10, 2]`` joint positions, one row per control step.
      is_standing: ``[T, 10]`` bool or None.
      fps: frames per second (25 with ``stride=2`` is real time at 0.02 s
        per control step).
      stride: draw every ``stride``-th state.
      titles: optional per-state titles (``len == T``; default the time).

    Returns:
      ``str(path)``.
    """
    positions = _check(positions, 3)
    standing = None if is_standing is None else np.asarray(is_standing, bool)
    frames = (
        render_frame(
            positions[t],
            None if standing is None else standing[t],
            title=titles[t] if titles is not None else f"t = {0.02 * t:.2f} s",
            size=size,
            dpi=dpi,
        )
        for t in range(0, positions.shape[0], stride)
    )
    return figures.write_gif(path, frames, fps=fps)
