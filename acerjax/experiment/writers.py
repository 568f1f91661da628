"""Metric writers: a sweep's episode rows sent to TensorBoard or W&B as well.

The CSV stays the record; a writer gets, once per chunk, the rows the CSV got
(per learner and finished episode: return, length, reward per step, success,
step-sizes) and the chunk's throughput. A resumed run rewinds every writer to
the chunks its checkpoint covers, as it rewinds the CSV, and replays the rest:

    writer.rewind(next_chunk, kept)   # kept: the CSV's rows of chunks < next
    writer.write(chunk, rows, throughput)
    ...
    writer.close()

so an interrupted-then-resumed run shows each point once.
:class:`~acerjax.experiment.tb_writer.TensorBoardWriter` (extra
``[tensorboard]``) writes one TensorBoard run per learner;
:class:`~acerjax.experiment.wandb_writer.WandbWriter` (extra ``[wandb]``) one
W&B run per sweep. The sweep scripts take ``--tensorboard DIR`` and
``--wandb PROJECT`` (:func:`add_writer_flags`).
"""

from __future__ import annotations

import argparse
import importlib.util
import pathlib
import time
from collections.abc import Mapping, Sequence
from typing import Any, Protocol

# The sweep's CSV columns a writer sends, in this order; the step-size and
# success columns of a row are numbers or booleans, ``seed`` an int.
METRICS = (
    "return",
    "length",
    "reward_per_step",
    "success",
    "actor_step_size",
    "critic_step_size",
)

# The extra each writer needs: (module to import, pip extra, flag).
EXTRAS = {
    "tensorboard": ("tensorboardX", "tensorboard", "--tensorboard"),
    "wandb": ("wandb", "wandb", "--wandb"),
}


class MetricWriter(Protocol):
    """What the sweep calls on a writer (see the module docstring)."""

    def rewind(self, next_chunk: int, kept: Sequence[Mapping[str, Any]]) -> None:
        """Forgets what was written for chunks >= ``next_chunk``.

        ``kept``: the CSV's rows of the chunks before (as read back: strings).
        """

    def write(
        self,
        chunk: int,
        rows: Sequence[Mapping[str, Any]],
        throughput: Mapping[str, float] | None,
    ) -> None:
        """Writes one chunk's rows and its throughput (``None``: not measured)."""

    def close(self) -> None:
        """Flushes and releases the writer."""


def require(backend: str):
    """Imports ``backend``'s library, or raises an ImportError naming its extra."""
    module = EXTRAS[backend][0]
    try:
        return importlib.import_module(module)
    except ImportError as e:
        raise ImportError(missing_extra(backend)) from e


def missing_extra(backend: str) -> str:
    """The one-line message for a writer whose library is not installed."""
    module, extra, flag = EXTRAS[backend]
    return (
        f"{flag} needs the optional extra [{extra}] ({module} is not installed): "
        f"pip install 'acerjax[{extra}]'"
    )


def add_writer_flags(p: argparse.ArgumentParser) -> None:
    """Adds ``--tensorboard DIR`` and ``--wandb PROJECT`` to a sweep script."""
    p.add_argument(
        "--tensorboard",
        metavar="DIR",
        default=None,
        help="also write TensorBoard event files, one run per learner "
        "(setting/seedK), under DIR (extra [tensorboard])",
    )
    p.add_argument(
        "--wandb",
        metavar="PROJECT",
        default=None,
        help="also log to Weights & Biases project PROJECT, one run per sweep "
        "(extra [wandb]; WANDB_MODE=offline works without a network)",
    )


def check_writer_flags(args: argparse.Namespace) -> str | None:
    """The error of the first writer flag whose extra is missing, else ``None``."""
    for backend in ("tensorboard", "wandb"):
        module = EXTRAS[backend][0]
        if getattr(args, backend, None) and importlib.util.find_spec(module) is None:
            return missing_extra(backend)
    return None


def make_writers(args: argparse.Namespace, spec, out: pathlib.Path) -> list:
    """The writers the flags ask for (``spec``: the sweep's ``SweepSpec``).

    Raises:
      ValueError: a writer flag in a run of several processes (each sees only
        its own learners' rows, and rewinding the shared folders would cut
        the other processes' runs).
    """
    import jax

    wanted = [f for f in ("tensorboard", "wandb") if getattr(args, f, None)]
    if wanted and jax.process_count() > 1:
        raise ValueError(f"--{wanted[0]} logs a sweep of one process only")
    writers = []
    if "tensorboard" in wanted:
        from acerjax.experiment.tb_writer import TensorBoardWriter

        # The sweep is known by its CSV: one folder of runs per CSV.
        owner = str((out / f"{spec.name}_curves.csv").resolve())
        writers.append(TensorBoardWriter(args.tensorboard, owner=owner))
    if "wandb" in wanted:
        from acerjax.experiment.wandb_writer import WandbWriter

        config = {
            "env": type(spec.config.env).__name__,
            "constants": list(spec.constants),
            "include_fixed_point": spec.include_fixed_point,
            "seeds": spec.seeds,
            "episodes": spec.episodes,
            "env_steps": spec.env_steps,
            "chunk_steps": spec.chunk_steps,
            "comp_steps": spec.config.comp_steps,
            "seed": spec.seed,
        }
        writers.append(
            WandbWriter(args.wandb, out_dir=out, name=spec.name, config=config)
        )
    return writers


class ChunkClock:
    """Per-chunk throughput for the writers, only where it was measured.

    The sweep calls :meth:`rewind` when the runner rewinds its logs,
    :meth:`computed` when a chunk really runs, and :meth:`lap` when a chunk is
    logged. A chunk replayed from its checkpoint on resume was not computed
    by this process, and the first chunk a process computes includes the
    compilation: neither has a throughput.
    """

    def __init__(self, env_steps_per_chunk: int):
        self.env_steps_per_chunk = env_steps_per_chunk
        self._last: float | None = None
        self._ran = False
        self._computed = 0

    def rewind(self) -> None:
        self._last, self._ran, self._computed = None, False, 0

    def computed(self) -> None:
        self._ran = True
        self._computed += 1

    def lap(self) -> dict[str, float] | None:
        now, last, ran = time.perf_counter(), self._last, self._ran
        self._last, self._ran = now, False
        if not ran or last is None or self._computed < 2:
            return None
        seconds = now - last
        return {
            "env_steps_per_second": self.env_steps_per_chunk / seconds,
            "chunk_seconds": seconds,
        }
