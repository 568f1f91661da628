"""Progress of a chunked run: a tqdm bar on a terminal, a line per chunk in a log.

The bar counts environment steps (tqdm's rate reads "step/s"), advances once
per finished chunk and shows what ``stats_fn`` extracts from the chunk's
metrics as its postfix. Where stderr is no terminal (a log file, a remote
job), each chunk writes one line instead: the chunk, the same statistics,
elapsed time and an estimate of the time left.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable, Mapping
from typing import IO, Any

import numpy as np
import tqdm

from acerjax.acer.config import check_int


class ChunkProgress:
    """Progress that :func:`~acerjax.experiment.runner.run_chunks` drives.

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
        fraction_fn: Callable[[Any], float] | None = None,
        totals: Mapping[str, float] | None = None,
        enabled: bool | None = None,
        desc: str = "train",
        file: IO[str] | None = None,
    ):
        """Configures the progress; it starts with :meth:`start`.

        Args:
          env_steps_per_chunk: environment steps of one chunk, summed over
            the vmapped learners.
          stats_fn: a chunk's metrics to ``{name: scalar}`` for the postfix,
            e.g. ``{"return": metrics["train/return"].mean()}``.
          fraction_fn: a chunk's metrics to the fraction of the run done, for
            the time left of a run that may stop early; ``None``: chunks.
          totals: ``{name: total}`` of statistics shown as ``value/total``.
          enabled: ``True`` draws the bar, ``False`` shows nothing, ``None``
            draws it on a terminal and writes a line per chunk elsewhere.
          desc: the bar's (and the lines') label.
          file: where to draw; ``None`` is stderr.

        Raises:
          ValueError: ``env_steps_per_chunk`` < 1.
        """
        check_int("env_steps_per_chunk", env_steps_per_chunk)
        self.env_steps_per_chunk = env_steps_per_chunk
        self.stats_fn = stats_fn
        self.fraction_fn = fraction_fn
        self.totals = dict(totals or {})
        self.enabled = enabled
        self.desc = desc
        self.file = file
        self._bar: tqdm.tqdm | None = None
        self._lines = False
        self._chunk = self._total = 0
        # (time, fraction done) at start and at the first update: the estimate
        # uses the rate after the first chunk, which also paid the compilation.
        self._marks: list[tuple[float, float]] = []

    def start(self, *, first_chunk: int, total_chunks: int) -> None:
        """Starts the progress, already past the chunks a resumed run skips."""
        self.close()
        self._file = sys.stderr if self.file is None else self.file
        tty = bool(getattr(self._file, "isatty", lambda: False)())
        self._lines = self.enabled is None and not tty
        self._chunk, self._total = first_chunk, total_chunks
        self._marks = [(time.monotonic(), first_chunk / total_chunks)]
        self._bar = tqdm.tqdm(
            total=total_chunks * self.env_steps_per_chunk,
            initial=first_chunk * self.env_steps_per_chunk,
            unit="step",
            unit_scale=True,
            desc=self.desc,
            file=self._file,
            disable=not (self.enabled or (self.enabled is None and tty)),
            mininterval=0.0,  # chunks are minutes apart: draw every update
            dynamic_ncols=True,
        )

    @property
    def active(self) -> bool:
        """Whether the progress is started and shows something."""
        return self._bar is not None and (self._lines or not self._bar.disable)

    def update(self, metrics: Any) -> None:
        """Advances by one chunk and shows the statistics of its ``metrics``."""
        if self._bar is None:
            raise RuntimeError("ChunkProgress.update called before start")
        self._chunk += 1
        stats = {}
        if self.active and self.stats_fn is not None:
            # Only when shown: stats_fn may pull device arrays to the host.
            stats = {k: float(np.asarray(v)) for k, v in self.stats_fn(metrics).items()}
        if self._lines:
            shown = "".join(
                f", {k} {v:.4g}"
                + (f"/{self.totals[k]:.4g}" if k in self.totals else "")
                for k, v in stats.items()
            )
            print(
                f"{self.desc}: chunk {self._chunk}/{self._total}{shown}, "
                f"{self._times(metrics)}",
                file=self._file,
                flush=True,
            )
        elif stats:
            postfix = {k: f"{v:.4g}" for k, v in stats.items()}
            self._bar.set_postfix(postfix, refresh=False)
        self._bar.update(self.env_steps_per_chunk)

    def _times(self, metrics: Any) -> str:
        """``elapsed m:ss, ETA m:ss`` after this chunk."""
        now = time.monotonic()
        if self.fraction_fn is None:
            done = self._chunk / self._total
        else:
            done = min(max(float(self.fraction_fn(metrics)), 0.0), 1.0)
        if len(self._marks) == 1:
            self._marks.append((now, done))
        # The rate since the first update, else since the start.
        t, f = self._marks[1] if done > self._marks[1][1] else self._marks[0]
        if done >= 1.0:
            eta = "done"
        else:
            eta = _clock((now - t) / (done - f) * (1.0 - done)) if done > f else "?"
        return f"elapsed {_clock(now - self._marks[0][0])}, ETA {eta}"

    def close(self) -> None:
        """Closes the bar (a no-op when it is not open)."""
        if self._bar is not None:
            self._bar.close()
            self._bar = None


def _clock(seconds: float) -> str:
    """``h:mm:ss`` (or ``m:ss``) of a duration."""
    s = int(round(seconds))
    h, m = divmod(s // 60, 60)
    return f"{h}:{m:02d}:{s % 60:02d}" if h else f"{m}:{s % 60:02d}"
