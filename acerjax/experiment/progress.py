"""A host-side tqdm progress bar over chunks: env steps/s and live statistics.

The bar counts environment steps (so tqdm's rate reads "step/s"), advances once
per finished chunk, and shows what ``stats_fn`` extracts from the chunk's
metrics (e.g. the mean return) as its postfix. It lives outside ``jit``; the
runner calls it between chunks, when the carry is on the host anyway.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import IO, Any

import numpy as np
import tqdm


class ChunkProgress:
    """A progress bar that :func:`~acerjax.experiment.runner.run_chunks` drives.

    Example:
      >>> import io
      >>> out = io.StringIO()
      >>> bar = ChunkProgress(
      ...     env_steps_per_chunk=1000,
      ...     stats_fn=lambda m: {"return": m["train/return"].mean()},
      ...     enabled=True,
      ...     file=out,
      ... )
      >>> bar.start(first_chunk=0, total_chunks=2)
      >>> bar.update({"train/return": np.array([1.0, 2.0])})
      >>> bar.close()
      >>> "1.00k/2.00k" in out.getvalue(), "return=1.5" in out.getvalue()
      (True, True)
    """

    def __init__(
        self,
        *,
        env_steps_per_chunk: int,
        stats_fn: Callable[[Any], Mapping[str, Any]] | None = None,
        enabled: bool | None = None,
        desc: str = "train",
        file: IO[str] | None = None,
    ):
        """Configures the bar; it is drawn by :meth:`start`.

        Args:
          env_steps_per_chunk: environment steps one chunk performs, summed
            over all vmapped learners (the rate is total steps per second).
          stats_fn: maps a chunk's metrics to ``{name: scalar}`` for the
            postfix, e.g. ``{"return": metrics["train/return"].mean()}``.
          enabled: ``True`` always draws, ``False`` never, ``None`` draws only
            when ``file`` is a terminal (tqdm's rule).
          desc: the bar's label.
          file: where to draw; ``None`` is stderr.

        Raises:
          ValueError: ``env_steps_per_chunk`` < 1.
        """
        if not isinstance(env_steps_per_chunk, int) or env_steps_per_chunk < 1:
            raise ValueError(
                f"env_steps_per_chunk must be an int >= 1, got {env_steps_per_chunk!r}"
            )
        self.env_steps_per_chunk = env_steps_per_chunk
        self.stats_fn = stats_fn
        self.enabled = enabled
        self.desc = desc
        self.file = file
        self._bar: tqdm.tqdm | None = None

    def start(self, *, first_chunk: int, total_chunks: int) -> None:
        """Draws the bar, already advanced past the chunks a resumed run skips.

        Args:
          first_chunk: the first chunk this process will run.
          total_chunks: the run's total number of chunks.
        """
        self.close()
        self._bar = tqdm.tqdm(
            total=total_chunks * self.env_steps_per_chunk,
            initial=first_chunk * self.env_steps_per_chunk,
            unit="step",
            unit_scale=True,
            desc=self.desc,
            file=self.file,
            # tqdm: disable=None means "disable unless the file is a TTY".
            disable=None if self.enabled is None else not self.enabled,
            mininterval=0.0,  # chunks are minutes apart: draw every update
            dynamic_ncols=True,
        )

    @property
    def active(self) -> bool:
        """Whether the bar is started and drawing."""
        return self._bar is not None and not self._bar.disable

    def update(self, metrics: Any) -> None:
        """Advances the bar by one chunk and refreshes the postfix.

        Args:
          metrics: the finished chunk's metrics, passed to ``stats_fn``.
        """
        if self._bar is None:
            raise RuntimeError("ChunkProgress.update called before start")
        if self.active and self.stats_fn is not None:
            # Only when drawing: stats_fn may pull device arrays to the host.
            stats = {k: float(np.asarray(v)) for k, v in self.stats_fn(metrics).items()}
            self._bar.set_postfix(
                {k: f"{v:.4g}" for k, v in stats.items()}, refresh=False
            )
        self._bar.update(self.env_steps_per_chunk)

    def close(self) -> None:
        """Closes the bar (a no-op when it is not open)."""
        if self._bar is not None:
            self._bar.close()
            self._bar = None
