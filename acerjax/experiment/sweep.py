"""A paper sweep as one vmapped, chunked, resumable program.

Fixed point and every constant step-size, ``seeds`` runs each, are one batch
of learners (``acerjax.acer.hparam_grid``) advanced together by one jitted
``vmap``ped chunk of environment steps, sharded over every device (padded
with copies of the last learner, dropped from every output;
``docs/scaling.md``). Seed ``k`` of every setting starts from the same key
(common random numbers). After each chunk the episodes it finished go to
``{name}_curves.csv`` (with several processes, each logs its own learners to
``{name}_curves.p{k}.csv``, merged at the end); the carry is checkpointed
every ``checkpoint_every_s`` seconds, at the end and when the process is told
to stop (SIGTERM or SIGINT: the chunk in flight is finished and saved, the run
returns ``stopped_by_request``, the scripts exit with
:data:`~acerjax.experiment.runner.EXIT_STOPPED`); rerunning the same command
resumes. The run ends when every learner has finished ``episodes`` episodes,
or after ``env_steps`` steps.

:func:`run_sweep` is named steps: :func:`build_batch`, :func:`announce`
(refuses a sweep whose state cannot fit the device, says what is built),
:func:`compile_programs`, then :func:`~acerjax.experiment.runner.run_chunks`
(restore or init, run a chunk, checkpoint, :func:`log_chunk`, progress,
:func:`should_stop`) and :func:`finish` (merged CSV, figures, summary).
"""

from __future__ import annotations

import dataclasses
import json
import math
import pathlib
import re
import sys
import time
from collections.abc import Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from acerjax.acer import AcerConfig, hparam_grid, make_learner, validate_hparams
from acerjax.acer.config import check_int
from acerjax.analysis import CURVE_COLUMNS, learning_curves, plot_sweep
from acerjax.analysis.curves import read_curves_csv, reward_per_step
from acerjax.experiment import memory
from acerjax.experiment.ablation import Arm, describe_arms, learner_batch
from acerjax.experiment.csvlog import CsvLogger, merge_logs
from acerjax.experiment.progress import ChunkProgress
from acerjax.experiment.runner import (
    STOP_SIGNALS,
    RunResult,
    StopOnSignal,
    check_seconds,
    run_chunks,
)
from acerjax.experiment.sharding import (
    gather,
    is_primary,
    learner_mesh,
    learner_sharding,
    local_rows,
    maybe_initialize_distributed,
    pad_learners,
    shard_learners,
    sync_processes,
    unpad,
)
from acerjax.experiment.writers import ChunkClock, MetricWriter

# The extra leading column of a per-process log: the learner's index in the
# batch, which orders the merged rows as one process orders them.
LEARNER = "learner"


@dataclasses.dataclass(frozen=True)
class SweepSpec:
    """What to run.

    Attributes:
      name: file prefix of the results (``"octopus"`` → ``octopus_curves.csv``).
      config: the learner's static config (its ``hparams`` are the base).
      constants: constant step-sizes (actor = critic) compared with the fixed
        point (with ``include_fixed_point``).
      seeds: runs per setting; ``seed``: the base PRNG seed.
      episodes: stop once every learner finished this many episodes (and log
        only those); ``None`` runs ``env_steps`` steps.
      env_steps: the most environment steps per learner.
      chunk_steps: environment steps per jitted chunk: the grain of the log,
        of the progress and of a graceful stop.
      checkpoint_every_s: wall-clock seconds between checkpoints (0: after
        every chunk); the last chunk and a stopped run's are saved as well. A
        kill -9 loses the chunks since the last save, which the resumed run
        computes again. It does not change the results (it is no part of the
        checkpoint's configuration).
      stop_on_signal: SIGTERM and SIGINT stop the run after the chunk in
        flight, saved (:class:`~acerjax.experiment.runner.StopOnSignal`).
      arms: further settings on the learner axis, after the paper grid
        (:class:`~acerjax.experiment.ablation.Arm`, numeric overrides only:
        one program; :func:`~acerjax.experiment.ablation.programs` splits a
        grid with static ones into sweeps).
    """

    name: str
    config: AcerConfig
    constants: tuple[float, ...]
    include_fixed_point: bool = True
    seeds: int = 10
    episodes: int | None = 240
    env_steps: int = 120_000
    chunk_steps: int = 2_000
    seed: int = 0
    checkpoint_every_s: float = 180.0
    stop_on_signal: bool = True
    arms: tuple[Arm, ...] = ()

    def __post_init__(self):
        for field in ("seeds", "env_steps", "chunk_steps"):
            check_int(field, getattr(self, field))
        check_seconds("checkpoint_every_s", self.checkpoint_every_s)
        if self.episodes is not None:
            check_int("episodes", self.episodes)
        if self.episodes is not None and self.episodes > self.config.max_episodes:
            raise ValueError(
                f"episodes={self.episodes} exceeds config.max_episodes="
                f"{self.config.max_episodes}"
            )
        if any(not (c > 0) for c in self.constants):
            raise ValueError(f"constants must be positive: {self.constants}")
        if not self.constants and not self.include_fixed_point and not self.arms:
            raise ValueError(
                "constants is empty and include_fixed_point is False: that leaves"
                " nothing to run"
            )
        if self.arms:
            # A static override or a name of the paper grid is refused here.
            _learners(self)

    @property
    def total_chunks(self) -> int:
        return math.ceil(self.env_steps / self.chunk_steps)


@dataclasses.dataclass(frozen=True)
class SweepResult:
    """Paths and timings of a finished sweep.

    ``metrics`` holds the final metrics of the learners ``learners`` (indices
    into ``names``): every learner with one process, this process's own with
    several. ``figures`` is empty on processes other than 0, and on a run
    stopped by a signal (``stopped_by_request``: rerun it to go on), whose
    CSV and summary hold the chunks done so far.
    """

    csv_path: pathlib.Path
    summary_path: pathlib.Path
    figures: list[pathlib.Path]
    names: list[str]
    metrics: dict
    wall_seconds: float
    chunks_run: int
    resumed_from: int | None
    learners: list[int] = dataclasses.field(default_factory=list)
    stopped_by_request: bool = False


def _learner_stats(metrics):
    """The few per-learner numbers the bar, the stop test and the summary need."""
    count = metrics["episode/count"]
    ret = metrics["episode/return"]
    last = jnp.clip(count - 1, 0, ret.shape[1] - 1)
    return {
        "count": count,
        "fault": metrics["fault/flag"],
        "env_steps": metrics["train/env_steps"],
        "last_return": jnp.take_along_axis(ret, last[:, None], axis=1)[:, 0],
    }


def all_faulted(names: Sequence[str], fault: np.ndarray) -> list[str]:
    """Settings all of whose learners were frozen (``[B]`` names and flags)."""
    fault, of = np.asarray(fault, bool), np.asarray(names)
    return [name for name in dict.fromkeys(names) if fault[of == name].all()]


def merge_process_curves(
    out_dir: str | pathlib.Path, name: str, processes: int | None = None
) -> pathlib.Path:
    """Merges a multi-process sweep's logs into ``{name}_curves.csv``.

    Process ``k`` logs its own learners' episodes to ``{name}_curves.p{k}.csv``
    with a leading ``learner`` column (the index in the batch); the merge
    orders the rows by chunk, learner and episode and drops that column: the
    table one process writes, text for text. :func:`run_sweep` calls it at the
    end; call it to look at an unfinished run.

    Args:
      out_dir: the sweep's results folder.
      name: the sweep's name (``SweepSpec.name``).
      processes: how many per-process logs there must be (``None``: any).

    Returns:
      The merged file's path.

    Raises:
      ValueError: no per-process logs, or not ``processes`` of them.
    """
    pattern = re.compile(rf"{re.escape(name)}_curves\.p(\d+)\.csv")
    files = pathlib.Path(out_dir).iterdir()
    found = {int(m[1]): f for f in files if (m := pattern.fullmatch(f.name))}
    paths = [found[k] for k in sorted(found)]
    if processes is not None and len(paths) != processes:
        raise ValueError(f"expected {processes} per-process logs, found {paths}")
    return merge_logs(
        paths,
        pathlib.Path(out_dir) / f"{name}_curves.csv",
        sort_by=(LEARNER, "episode"),
        drop=(LEARNER,),
    )


@dataclasses.dataclass(frozen=True)
class SweepBatch:
    """The learners of a sweep, laid out over the devices (:func:`build_batch`).

    ``hparams`` and ``keys`` are ``[P]`` (``num`` padded to a multiple of the
    device count), sharded over ``mesh``; ``names`` and ``seed_of`` are the
    setting name and seed index of each of the ``num`` real learners.
    """

    learner: Any
    hparams: Any
    keys: jax.Array
    names: list[str]
    seed_of: list[int]
    mesh: jax.sharding.Mesh

    @property
    def sharding(self) -> jax.sharding.NamedSharding:
        return learner_sharding(self.mesh)

    @property
    def num(self) -> int:
        return len(self.names)

    @property
    def num_padded(self) -> int:
        return int(self.keys.shape[0])


def build_batch(spec: SweepSpec, devices: Sequence[jax.Device] | None) -> SweepBatch:
    """Step 1: the grid of settings × seeds, padded and sharded over ``devices``.

    With several processes each builds the same keys and hparams and keeps
    the rows of its own devices: global arrays.
    """
    learner = make_learner(spec.config)
    hparams, names, seed_of = _learners(spec)
    validate_hparams(spec.config, hparams)
    # split(key, n)[:m] == split(key, m) (threefry, partitionable): seed k
    # has one key whatever the largest seed count of the batch.
    num_keys = max([spec.seeds, *(a.seeds for a in spec.arms)])
    seed_keys = jax.random.split(jax.random.key(spec.seed), num_keys)
    keys = seed_keys[jnp.asarray(seed_of)]
    mesh = learner_mesh(devices)
    (keys, hparams), _ = pad_learners((keys, hparams), mesh.size)
    keys, hparams = shard_learners((keys, hparams), mesh)
    return SweepBatch(learner, hparams, keys, names, seed_of, mesh)


def _learners(spec: SweepSpec):
    """``(hparams [B], names, seed_of)``: the paper grid, then the arms."""
    parts = []
    if spec.constants or spec.include_fixed_point:
        hparams, names = hparam_grid(
            spec.config.hparams,
            list(spec.constants),
            include_fixed_point=spec.include_fixed_point,
            num_seeds=spec.seeds,
        )
        parts.append((hparams, names, [i % spec.seeds for i in range(len(names))]))
    if spec.arms:
        paper = set(parts[0][1]) if parts else set()
        clash = sorted(paper & {a.name for a in spec.arms})
        if clash:
            raise ValueError(f"arms repeat settings of the paper grid: {clash}")
        parts.append(learner_batch(spec.config, spec.arms))
    hparams = jax.tree.map(lambda *xs: jnp.concatenate(xs), *[p[0] for p in parts])
    return hparams, sum((p[1] for p in parts), []), sum((p[2] for p in parts), [])


def announce(
    spec: SweepSpec, batch: SweepBatch, *, enabled: bool = True, file=None
) -> memory.MemoryEstimate:
    """Step 1b, before anything compiles: the memory check, then one line.

    Compiling the chunk program takes a minute or more on a CPU, with no
    output; the line says what is being built (learners, their state in
    bytes against the device's memory) and that compiling comes first.

    Raises:
      memory.SweepTooLarge: the learners' state exceeds the memory.
    """
    e = memory.estimate(batch.learner, batch.hparams, batch.keys, batch.mesh)
    memory.check_fits(e)
    if enabled and is_primary():
        device = batch.mesh.devices.flat[0]
        kind = getattr(device, "device_kind", device.platform)
        on = f"{batch.mesh.size} × {kind}" if batch.mesh.size > 1 else kind
        room = f" of {memory.size(e.available)} {e.where}" if e.available else ""
        print(
            f"{spec.name}: {batch.num} learners ({len(set(batch.names))} settings "
            f"× {spec.seeds} seeds) on {on}, state {memory.size(e.needed)}{room}; "
            f"compiling the {spec.chunk_steps}-step chunk first (a minute or more "
            "on a CPU), then a report per chunk",
            file=file or sys.stderr,
            flush=True,
        )
    return e


def compile_programs(spec: SweepSpec, batch: SweepBatch):
    """Step 2: the jitted programs ``(init_fn, chunk_fn, observe)``.

    ``chunk_fn`` advances every learner by ``spec.chunk_steps`` steps and
    adds ``episode/count_at_start`` to its metrics; ``observe`` makes the
    :class:`ChunkView` the log, the progress and the stop test read. Fixed
    in/out shardings keep the donated carry split over the devices.
    """
    sharding = batch.sharding
    init = jax.jit(batch.learner.jit_batched_init(), out_shardings=sharding)
    run = jax.jit(
        batch.learner.jit_batched_run(spec.chunk_steps),
        in_shardings=sharding,
        out_shardings=sharding,
        donate_argnums=(0,),
    )
    learner_stats = jax.jit(_learner_stats, out_shardings=sharding)

    def init_fn():
        return init(batch.keys, batch.hparams)

    def chunk_fn(state):
        # Read before the call: ``run`` donates (and so deletes) its input.
        start = jnp.copy(state.table.count)
        state, metrics = run(state, batch.hparams)
        return state, dict(metrics, **{"episode/count_at_start": start})

    def observe(metrics) -> ChunkView:
        # This process's own rows of the metrics (one host copy, for the CSV)
        # and a few numbers of every learner (an all-gather of [P] vectors,
        # for the progress, the stop test and the summary); the padded
        # copies dropped from both.
        rows, local = local_rows(metrics)
        real = rows < batch.num
        return ChunkView(
            learners=rows[real].tolist(),
            local=jax.tree.map(lambda x: x[real], local),
            stats=unpad(gather(learner_stats(metrics)), batch.num),
        )

    return init_fn, chunk_fn, observe


@dataclasses.dataclass(frozen=True)
class ChunkView:
    """What the host sees of one chunk's metrics.

    Attributes:
      learners: the batch indices of this process's real learners.
      local: their metrics (NumPy, one row per entry of ``learners``).
      stats: ``count``, ``fault``, ``env_steps``, ``last_return`` of every
        real learner (``[num]`` each, from every process).
    """

    learners: list[int]
    local: dict
    stats: dict


def checkpoint_config(spec: SweepSpec, batch: SweepBatch) -> dict:
    """What a checkpoint must have been written under to be resumed."""
    c = spec.config
    config = {
        "name": spec.name,
        "env": type(c.env).__name__,
        "config": {
            f.name: repr(getattr(c, f.name))
            for f in dataclasses.fields(c)
            if f.name not in ("env", "num_env_steps")
        },
        "constants": list(spec.constants),
        "include_fixed_point": spec.include_fixed_point,
        "seeds": spec.seeds,
        "episodes": spec.episodes,
        "chunk_steps": spec.chunk_steps,
        "seed": spec.seed,
    }
    if spec.arms:  # absent otherwise: older checkpoints still resume
        config["arms"] = describe_arms(spec.arms)
    if batch.num_padded != batch.num:
        # The carry's shape holds the padding: a checkpoint resumes only on a
        # device count that pads to the same size (no padding is always alike).
        config["padded_learners"] = batch.num_padded
    if jax.process_count() > 1:
        # Each process's log holds its own learners' rows: resuming with
        # another process count would leave the logs incomplete.
        config["processes"] = jax.process_count()
    return config


def open_log(spec: SweepSpec, out: pathlib.Path) -> CsvLogger:
    """The episode log: ``{name}_curves.csv``, or this process's own log."""
    if jax.process_count() == 1:
        return CsvLogger(out / f"{spec.name}_curves.csv", CURVE_COLUMNS)
    path = out / f"{spec.name}_curves.p{jax.process_index()}.csv"
    return CsvLogger(path, (LEARNER, *CURVE_COLUMNS))


def log_chunk(log, spec: SweepSpec, batch: SweepBatch, chunk: int, view) -> list:
    """Step 3 (after each chunk): appends the episodes the chunk finished.

    Returns:
      The rows appended (dicts of the CSV's columns).
    """
    m = {k: v for k, v in view.local.items() if k.startswith("episode/")}
    capacity = m["episode/return"].shape[1]
    rows = []
    for j, i in enumerate(view.learners):  # row j of ``m`` is learner i
        stop = min(int(m["episode/count"][j]), capacity, spec.episodes or capacity)
        for e in range(int(m["episode/count_at_start"][j]), stop):
            ret, length = m["episode/return"][j, e], int(m["episode/length"][j, e])
            rows.append(
                ({LEARNER: int(i)} if jax.process_count() > 1 else {})
                | {
                    "setting": batch.names[i],
                    "seed": batch.seed_of[i],
                    "episode": e,
                    "return": float(ret),
                    "length": length,
                    "reward_per_step": reward_per_step(ret, length),
                    "forward_speed": _speed(m["episode/forward_speed"][j, e]),
                    "success": bool(m["episode/success"][j, e]),
                    "actor_step_size": float(m["episode/actor_step_size"][j, e]),
                    "critic_step_size": float(m["episode/critic_step_size"][j, e]),
                }
            )
    log.append(chunk, rows)
    return rows


def _speed(value) -> float | str:
    """An episode's forward speed for the CSV: empty without one (octopus)."""
    return float(value) if np.isfinite(value) else ""


def make_progress(spec: SweepSpec, batch: SweepBatch, enabled: bool | None):
    """The bar (a terminal) or the per-chunk lines (a log); process 0 only."""

    def stats(view: ChunkView) -> dict:
        count, last = view.stats["count"], view.stats["last_return"]
        ran = count > 0
        mean = float(np.mean(last[ran])) if ran.any() else 0.0
        return {"episodes": int(count.min()), "return": mean}

    def fraction(view: ChunkView) -> float:
        steps = float(np.max(view.stats["env_steps"])) / spec.env_steps
        if spec.episodes is None:
            return steps
        return max(steps, float(_episodes_done(view).min()) / spec.episodes)

    return ChunkProgress(
        env_steps_per_chunk=spec.chunk_steps * batch.num,
        stats_fn=stats,
        fraction_fn=fraction,
        totals={} if spec.episodes is None else {"episodes": spec.episodes},
        enabled=enabled if is_primary() else False,
        desc=spec.name,
    )


def _episodes_done(view: ChunkView) -> np.ndarray:
    """Per learner its episodes, a frozen (faulted) learner counting as done."""
    return np.where(view.stats["fault"], np.inf, view.stats["count"])


def should_stop(spec: SweepSpec, view: ChunkView) -> bool:
    """Every learner finished ``spec.episodes`` episodes or was frozen."""
    if spec.episodes is None:
        return False
    return bool(np.all(_episodes_done(view) >= spec.episodes))


def figure_title(spec: SweepSpec, batch: SweepBatch, smooth: int) -> str:
    """What run a figure shows, and its smoothing (two lines)."""
    device = batch.mesh.devices.flat[0]
    kind = getattr(device, "device_kind", device.platform)
    devices = f"{batch.mesh.size} × {kind}" if batch.mesh.size > 1 else kind
    budget = (
        f"{spec.episodes} episodes"
        if spec.episodes
        else f"{spec.env_steps:,} env steps"
    )
    smoothing = (
        f"each run smoothed by a trailing mean over {smooth} episodes, then "
        "averaged over seeds"
        if smooth > 1
        else "averaged over seeds, no smoothing"
    )
    return (
        f"{spec.name}: {len(set(batch.names))} settings × {spec.seeds} seeds, "
        f"{budget}, comp_steps {spec.config.comp_steps}, {devices}\n{smoothing}"
    )


def finish(
    spec: SweepSpec,
    batch: SweepBatch,
    out: pathlib.Path,
    result: RunResult,
    *,
    wall: float,
    chunk_seconds: Sequence[float],
    smooth: int,
) -> SweepResult:
    """Step 4: merges the logs, writes the figures and the summary (process 0)."""
    view: ChunkView = result.seen
    csv_path = out / f"{spec.name}_curves.csv"
    summary_path = out / f"{spec.name}_summary.json"
    figures = []
    sync_processes("acerjax_sweep_logged")  # every per-process log is complete
    if is_primary():
        if jax.process_count() > 1:
            merge_process_curves(out, spec.name, jax.process_count())
        s, names = view.stats, batch.names
        if not result.stopped_by_request:  # a stopped run's time is up
            figures = plot_sweep(
                learning_curves(read_curves_csv(csv_path), smooth=smooth),
                out / "figures",
                prefix=spec.name,
                with_success=spec.episodes is not None,
                with_reward_per_step=spec.episodes is None,
                diverged=all_faulted(names, s["fault"]),
                title=figure_title(spec, batch, smooth),
            )
        ran = s["count"][~s["fault"]]  # a frozen learner stops counting
        summary = {
            "settings": list(dict.fromkeys(names)),
            "learners": batch.num,
            "env_steps_per_learner": int(np.max(s["env_steps"])),
            "episodes_min": int(ran.min()) if ran.size else 0,
            "faulted_learners": np.asarray(names)[s["fault"]].tolist(),
            "wall_seconds_this_process": wall,
            # Host time between chunk commits (the first includes compilation;
            # on a resume the first interval is the restore).
            "chunk_seconds": [round(float(t), 3) for t in chunk_seconds],
            "chunks_run_this_process": result.chunks_run,
            "resumed_from_chunk": result.resumed_from,
            "stopped_by_request": result.stopped_by_request,
            "checkpoints_saved": list(result.saved),
            "checkpoint_every_s": spec.checkpoint_every_s,
            "checkpoint_seconds": round(result.save_seconds, 3),
            "device": str(batch.mesh.devices.flat[0]),
            "device_count": batch.mesh.size,
            "process_count": jax.process_count(),
            "padded_learners": batch.num_padded - batch.num,
        }
        summary_path.write_text(json.dumps(summary, indent=1))
    sync_processes("acerjax_sweep_merged")  # the merged CSV exists everywhere
    return SweepResult(
        csv_path=csv_path,
        summary_path=summary_path,
        figures=figures,
        names=batch.names,
        metrics=view.local,
        wall_seconds=wall,
        chunks_run=result.chunks_run,
        resumed_from=result.resumed_from,
        learners=view.learners,
        stopped_by_request=result.stopped_by_request,
    )


def run_sweep(
    spec: SweepSpec,
    out_dir: str | pathlib.Path,
    *,
    ckpt_dir: str | pathlib.Path | None = None,
    resume: bool = True,
    progress: bool | None = None,
    smooth: int = 10,
    devices: Sequence[jax.Device] | None = None,
    deadline: float | None = None,
    writers: Sequence[MetricWriter] = (),
) -> SweepResult:
    """Runs (or resumes) a sweep and writes its CSV, figures and a summary.

    With several processes every one calls it alike, on folders all see
    (:func:`~acerjax.experiment.sharding.maybe_initialize_distributed` first).

    Args:
      spec: the sweep.
      out_dir: results folder: ``{name}_curves.csv``, ``figures/``,
        ``{name}_summary.json`` (and ``{name}_curves.p{k}.csv`` per process).
      ckpt_dir: checkpoint folder (default ``out_dir/checkpoints/{name}``).
      resume: ``False`` refuses to start when checkpoints exist.
      progress: ``True`` draws the bar, ``False`` shows nothing, ``None``
        draws it on a terminal and writes a line per chunk otherwise (only
        on process 0).
      smooth: moving-average window (episodes) of the figures.
      devices: the devices the learners are sharded over (default
        ``jax.devices()``, of every process).
      deadline: a ``time.time()`` after which no new chunk starts: the call
        ends after the chunk that passes it (checkpointed, logged), and
        rerunning resumes; ``None``: run to the end.
      writers: metric writers that get each chunk's CSV rows and throughput
        too, rewound with the CSV on resume (:mod:`acerjax.experiment.writers`);
        closed when the run ends. One process only.

    Returns:
      A :class:`SweepResult`.

    Raises:
      memory.SweepTooLarge: before compiling, if the learners' state alone
        exceeds the device's memory (the host's RAM on a CPU).
    """
    maybe_initialize_distributed()
    out = pathlib.Path(out_dir)
    ckpt = pathlib.Path(ckpt_dir) if ckpt_dir else out / "checkpoints" / spec.name
    if not resume and ckpt.exists() and any(ckpt.iterdir()):
        raise FileExistsError(f"{ckpt} holds checkpoints; pass resume=True")
    if writers and jax.process_count() > 1:
        raise ValueError("metric writers log a sweep of one process only")
    batch = build_batch(spec, devices)
    announce(spec, batch, enabled=progress is not False)
    init_fn, chunk_fn, observe = compile_programs(spec, batch)
    log = open_log(spec, out)
    chunk_times = [time.perf_counter()]

    clock = ChunkClock(spec.chunk_steps * batch.num)

    def on_chunk(chunk, carry, view):
        chunk_times.append(time.perf_counter())
        rows = log_chunk(log, spec, batch, chunk, view)
        throughput = clock.lap()
        for writer in writers:
            writer.write(chunk, rows, throughput)

    def on_rewind(next_chunk):
        log.rewind(next_chunk)
        clock.rewind()
        kept = read_curves_csv(log.path) if writers else []
        for writer in writers:
            writer.rewind(next_chunk, kept)

    def timed_chunk_fn(carry):
        clock.computed()
        return chunk_fn(carry)

    start = time.perf_counter()
    with StopOnSignal(STOP_SIGNALS if spec.stop_on_signal else ()) as stop:
        result = run_chunks(
            timed_chunk_fn,
            init_fn,
            total_chunks=spec.total_chunks,
            ckpt_dir=ckpt,
            config=checkpoint_config(spec, batch),
            observe=observe,
            on_chunk=on_chunk,
            on_rewind=on_rewind,
            progress=make_progress(spec, batch, progress),
            stop_when=lambda view: (
                should_stop(spec, view)
                or (deadline is not None and time.time() > deadline)
            ),
            place=lambda carry: shard_learners(carry, batch.mesh),
            sharding=batch.sharding,
            checkpoint_every_s=spec.checkpoint_every_s,
            stop_requested=stop,
        )
    # (After an error, wandb finishes its run at exit; TensorBoard's files
    # are complete after every chunk.)
    for writer in writers:
        writer.close()
    return finish(
        spec,
        batch,
        out,
        result,
        wall=time.perf_counter() - start,
        chunk_seconds=np.diff(chunk_times).tolist(),
        smooth=smooth,
    )
