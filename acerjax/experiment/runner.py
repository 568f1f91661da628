"""Run a learner as a sequence of jitted chunks, checkpointed on a wall-clock cadence.

    carry = init_fn()                          # or: restore the last checkpoint
    for c in range(first, total_chunks):
        carry, metrics = chunk_fn(carry)       # jitted, e.g. jit(vmap(chunk))
        seen = observe(metrics)                # once: e.g. host copies
        if due:                                # see below
            save {carry, metrics} as checkpoint c  # atomic
        on_chunk(c, carry, seen)               # host-side logging
        progress.update(seen)
        if stop_when(seen) or stop_requested(): break

A chunk is saved when ``checkpoint_every_s`` seconds have passed since the
last save (0: after every chunk), when it is the last one, when ``stop_when``
ends the run, and when ``stop_requested()`` says the process was told to stop
(:class:`StopOnSignal`: SIGTERM or SIGINT finish the chunk in flight, save it
and return; scripts then exit with :data:`EXIT_STOPPED`).

Rerunning the same command resumes: the newest committed checkpoint ``c`` is
restored (verified bit for bit), the logs are rewound to the chunks before
``c`` (dropping what chunks after the last save had logged), ``on_chunk(c,
...)`` is replayed from the checkpoint (it holds chunk ``c``'s metrics), then
chunk ``c + 1`` runs. So every chunk is logged exactly once whatever instant a
kill hits, and a resumed run ends in the state and with the logs of an
uninterrupted one; a kill -9 loses the chunks since the last save.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import os
import signal
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any, Generic, TypeVar

import jax
import jax.numpy as jnp
import numpy as np

from acerjax.acer.config import check_int
from acerjax.experiment.checkpoint import CheckpointStore, check_config
from acerjax.experiment.progress import ChunkProgress
from acerjax.experiment.sharding import gather, sync_processes

_log = logging.getLogger(__name__)

Carry = TypeVar("Carry")
Metrics = Any

# The exit status of a run stopped by a signal after saving its checkpoint:
# sysexits.h's EX_TEMPFAIL ("temporary failure, try again"), distinct from
# success (0), argparse's errors (2), ``timeout``'s 124 and death by a signal
# (128 + n): run the same command again to go on.
EXIT_STOPPED = 75
# What a graceful stop answers to: ``timeout``'s signal, and Ctrl-C.
STOP_SIGNALS = (signal.SIGTERM, signal.SIGINT)


class StopOnSignal:
    """Turns SIGTERM and SIGINT into a request to stop after the chunk in flight.

    A context manager: inside it the first of ``signals`` sets
    :attr:`requested` (pass :meth:`__call__` as ``run_chunks``'s
    ``stop_requested``) and puts the previous handlers back, so a second
    signal acts as it would have (SIGTERM ends the process, SIGINT raises
    ``KeyboardInterrupt``). Off the main thread, where Python cannot take
    signals, it does nothing.

    Example:
      >>> with StopOnSignal() as stop:
      ...     signal.raise_signal(signal.SIGTERM)
      ...     stop(), stop.signum == signal.SIGTERM
      (True, True)
    """

    def __init__(self, signals: Sequence[int] = STOP_SIGNALS):
        self.signals = tuple(signals)
        self.signum: int | None = None
        self._previous: dict[int, Any] = {}

    @property
    def requested(self) -> bool:
        return self.signum is not None

    def __call__(self) -> bool:
        return self.requested

    def _handle(self, signum, frame) -> None:
        self.signum = signum
        _log.warning(
            "%s: stopping after the chunk in flight (a second one stops at once)",
            signal.Signals(signum).name,
        )
        self._restore()

    def _restore(self) -> None:
        for signum, handler in self._previous.items():
            signal.signal(signum, handler)
        self._previous = {}

    def __enter__(self) -> StopOnSignal:
        if threading.current_thread() is threading.main_thread():
            for signum in self.signals:
                self._previous[signum] = signal.signal(signum, self._handle)
        return self

    def __exit__(self, *exc) -> None:
        self._restore()


@dataclasses.dataclass(frozen=True)
class RunResult(Generic[Carry]):
    """What :func:`run_chunks` returns.

    The final ``carry`` and ``metrics``, ``seen = observe(metrics)``, the
    chunk whose checkpoint the run resumed from (``None``: a fresh start), how
    many chunks it computed, whether ``stop_requested`` ended it before its
    end, the chunks it saved and the seconds those saves took.
    """

    carry: Carry
    metrics: Metrics
    seen: Any
    resumed_from: int | None
    chunks_run: int
    stopped_by_request: bool = False
    saved: tuple[int, ...] = ()
    save_seconds: float = 0.0


def run_chunks(
    chunk_fn: Callable[[Carry], tuple[Carry, Metrics]],
    init_fn: Callable[[], Carry],
    *,
    total_chunks: int,
    ckpt_dir: str | os.PathLike,
    config: Any,
    keep: int = 2,
    observe: Callable[[Metrics], Any] | None = None,
    on_chunk: Callable[[int, Carry, Any], None] | None = None,
    on_rewind: Callable[[int], None] | None = None,
    progress: ChunkProgress | None = None,
    stop_when: Callable[[Any], bool] | None = None,
    place: Callable[[Carry], Carry] | None = None,
    sharding: jax.sharding.Sharding | None = None,
    checkpoint_every_s: float = 0.0,
    stop_requested: Callable[[], bool] | None = None,
    clock: Callable[[], float] = time.monotonic,
) -> RunResult[Carry]:
    """Runs ``total_chunks`` chunks, resuming from the newest checkpoint.

    Args:
      chunk_fn: one chunk, already jitted: ``carry -> (carry, metrics)``. It
        must be deterministic given the carry (keys live in the carry) for a
        resumed run to equal an uninterrupted one.
      init_fn: builds the initial carry (on resume only traced, by
        ``jax.eval_shape``, for the structure).
      total_chunks: the run's length in chunks.
      ckpt_dir: the checkpoint directory of this run.
      config: the run's configuration; a checkpoint written under another
        one is refused (:class:`CheckpointError` naming the fields).
      keep: how many of the newest checkpoints are kept.
      observe: ``observe(metrics)``, once per committed chunk (and on
        resume): what ``on_chunk``, ``progress`` and ``stop_when`` are given,
        e.g. the few host copies they all need; ``None``: the metrics.
      on_chunk: ``on_chunk(c, carry, seen)`` after chunk ``c`` is committed,
        e.g. appending CSV rows.
      on_rewind: ``on_rewind(n)`` before anything is logged: forget what was
        logged for chunks >= ``n``, e.g. :meth:`CsvLogger.rewind`.
      progress: a progress bar to drive, or ``None``.
      stop_when: ``stop_when(seen)`` after each committed chunk (and on
        resume); ``True`` ends the run early. It must depend on the metrics
        alone, so a resumed run stops where an uninterrupted one would.
      place: ``place(carry)`` lays out the fresh or the restored carry, e.g.
        :func:`~acerjax.experiment.sharding.shard_learners`.
      sharding: the layout of every leaf of the carry and the metrics, e.g.
        ``learner_sharding(mesh)``: a checkpoint is restored straight into it
        (with several processes each reads only the shards it holds).
      checkpoint_every_s: save a chunk once this many seconds (of ``clock``)
        have passed since the last save or the start; 0: every chunk. The
        last chunk, the one ``stop_when`` stops at and the one in flight when
        a stop is requested are saved whatever the clock says.
      stop_requested: ``stop_requested()`` after each chunk; ``True`` saves
        it and returns (``RunResult.stopped_by_request``), e.g. a
        :class:`StopOnSignal`. With several processes, any one's request
        stops them all (one all-gather per chunk).
      clock: seconds, for the cadence (a test may pass a fake one).

    Returns:
      A :class:`RunResult`.

    Raises:
      ValueError: ``total_chunks`` or ``keep`` is not a positive int,
        ``checkpoint_every_s`` is not a finite number >= 0, or the directory
        holds a checkpoint past ``total_chunks``.
      CheckpointError: the newest checkpoint is corrupt, partial, from another
        configuration, or has another structure than ``init_fn``'s carry.

    Example:
      >>> import tempfile
      >>> @jax.jit
      ... def chunk_fn(carry):
      ...     carry = carry + 1
      ...     return carry, {"train/value": carry}
      >>> result = run_chunks(
      ...     chunk_fn, lambda: jnp.zeros((), jnp.int32),
      ...     total_chunks=3, ckpt_dir=tempfile.mkdtemp(), config={"lr": 0.1})
      >>> int(result.carry), result.resumed_from, result.chunks_run
      (3, None, 3)
    """
    check_int("total_chunks", total_chunks)
    check_int("keep", keep)
    check_seconds("checkpoint_every_s", checkpoint_every_s)
    observe = observe or (lambda metrics: metrics)

    def committed(chunk, carry, metrics):
        """Logs a committed chunk; whether the run stops after it."""
        seen = observe(metrics)
        if on_chunk is not None:
            on_chunk(chunk, carry, seen)
        return seen, stop_when is not None and stop_when(seen)

    # Opening the store removes what a killed save left behind.
    with CheckpointStore(ckpt_dir, keep=keep) as store:
        last = store.latest()
        if last is None:
            carry, first = _strong(init_fn()), 0
        else:
            if last >= total_chunks:
                raise ValueError(
                    f"total_chunks={total_chunks}, but {store.directory} already holds "
                    f"the checkpoint of chunk {last}: a longer run's directory?"
                )
            # Refuse a foreign checkpoint before tracing the learner for templates.
            check_config(store.path(last), config)
            # Structure only (no device work), weak types dropped as _strong does.
            carry_like = jax.tree.map(
                lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype),
                jax.eval_shape(init_fn),
            )
            like = {
                "carry": carry_like,
                "metrics": jax.eval_shape(chunk_fn, carry_like)[1],
            }
            restored = store.restore(last, like, config=config, sharding=sharding)
            _log.info("resuming from chunk %d in %s", last, store.directory)
            carry, metrics = restored["carry"], restored["metrics"]
            first = last + 1
        if place is not None:
            carry = place(carry)
        if on_rewind is not None:
            on_rewind(0 if last is None else last)
        if last is not None:
            # The checkpoint holds chunk ``last``'s metrics: log it again.
            seen, stop = committed(last, carry, metrics)
            if stop:
                return RunResult(carry, metrics, seen, last, 0)

        # With several processes: the chunk's first collective gives a late
        # peer only 30 s (Gloo on CPUs), and processes drift apart while they
        # restore or build the carry; meet on the coordination service first.
        sync_processes("acerjax_run_chunks_start")
        chunks_run, saved, save_seconds, stopped = 0, [], 0.0, False
        if progress is not None:
            progress.start(first_chunk=first, total_chunks=total_chunks)
        last_save = clock()
        try:
            for chunk in range(first, total_chunks):
                carry, metrics = chunk_fn(carry)
                carry = _strong(carry)
                chunks_run += 1
                seen = observe(metrics)
                stop = stop_when is not None and stop_when(seen)
                requested, late = _agreed(
                    stop_requested is not None and stop_requested(),
                    clock() - last_save >= checkpoint_every_s,
                )
                if late or stop or requested or chunk == total_chunks - 1:
                    start = time.perf_counter()
                    store.save(
                        chunk, {"carry": carry, "metrics": metrics}, config=config
                    )
                    save_seconds += time.perf_counter() - start
                    saved.append(chunk)
                    last_save = clock()
                if on_chunk is not None:
                    on_chunk(chunk, carry, seen)
                if progress is not None:
                    progress.update(seen)
                if stop or requested:
                    stopped = requested and not stop and chunk < total_chunks - 1
                    break
        finally:
            if progress is not None:
                progress.close()
        return RunResult(
            carry,
            metrics,
            seen,
            last,
            chunks_run,
            stopped_by_request=stopped,
            saved=tuple(saved),
            save_seconds=save_seconds,
        )


def check_seconds(name: str, value: Any) -> None:
    """Refuses a duration that is not a finite number >= 0, naming it."""
    ok = isinstance(value, (int, float)) and not isinstance(value, bool)
    if not (ok and math.isfinite(value) and value >= 0):
        raise ValueError(
            f"{name} must be a finite number of seconds >= 0, got {value!r}"
        )


def _agreed(requested: bool, late: bool) -> tuple[bool, bool]:
    """``(any process requested a stop, any process's save is due)``.

    With several processes every one must take the same branch (a save and
    a stop are collective): one all-gather of two flags makes them agree.
    """
    if jax.process_count() == 1:
        return requested, late
    flags = gather(np.asarray([[requested, late]], np.int32))
    return bool(flags[:, 0].any()), bool(flags[:, 1].any())


def _strong(tree: Carry) -> Carry:
    """Makes every leaf a strongly typed ``jax.Array``.

    A restored carry is strongly typed (checkpoints store dtypes, not JAX's
    weak-type flag); stripping weak types from a fresh carry as well makes
    ``chunk_fn`` see the same input types, hence run the same program, in a
    fresh and in a resumed run.
    """

    def strong(x):
        if hasattr(x, "dtype") and jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key):
            return x
        x = jnp.asarray(x)
        return jnp.asarray(x, dtype=x.dtype) if x.weak_type else x

    return jax.tree.map(strong, tree)
