"""Figure machinery the environments' drawings share: RGB frames, PNG files, GIFs.

Host-side only (matplotlib with the Agg canvas, pillow); nothing here is
traced by JAX. A drawing is a function ``draw(ax)`` that fills one matplotlib
``Axes``; :mod:`acerjax.envs.octopus.render` and
:mod:`acerjax.envs.paper_cheetah.render` supply theirs.
"""

from __future__ import annotations

import io
import os
from collections.abc import Callable, Iterable

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from PIL import Image

Draw = Callable[[Axes], None]


def _canvas(draw: Draw, size: tuple[float, float], dpi: int) -> FigureCanvasAgg:
    fig = Figure(figsize=size, dpi=dpi)
    canvas = FigureCanvasAgg(fig)
    draw(fig.add_subplot())
    return canvas


def render_rgb(draw: Draw, *, size: tuple[float, float], dpi: int) -> np.ndarray:
    """The drawing as an RGB image ``[H, W, 3]`` uint8 (``H = size[1]·dpi``)."""
    canvas = _canvas(draw, size, dpi)
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()


def write_png(
    path: str | os.PathLike, draw: Draw, *, size: tuple[float, float], dpi: int
) -> str:
    """Writes the drawing to a PNG file; returns ``str(path)``."""
    buffer = io.BytesIO()
    _canvas(draw, size, dpi).print_png(buffer)
    with open(path, "wb") as f:
        f.write(buffer.getvalue())
    return str(path)


def write_gif(
    path: str | os.PathLike, frames: Iterable[np.ndarray], *, fps: int
) -> str:
    """Writes RGB frames (``[H, W, 3]`` uint8 each) as a looping GIF.

    Returns:
      ``str(path)``.

    Raises:
      ValueError: no frames.
    """
    images = [Image.fromarray(frame).quantize(colors=64) for frame in frames]
    if not images:
        raise ValueError("write_gif needs at least one frame")
    images[0].save(
        path,
        save_all=True,
        append_images=images[1:],
        duration=max(1, round(1000 / fps)),
        loop=0,
    )
    return str(path)
