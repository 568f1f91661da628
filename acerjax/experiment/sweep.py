"""A paper sweep as one vmapped, chunked, resumable program.

Fixed point and every constant step-size, ``seeds`` runs each, are one batch
of learners (``acerjax.acer.hparam_grid``) advanced together by one jitted
``vmap``ped chunk of environment steps. After each chunk the whole carry is
checkpointed (:func:`~acerjax.experiment.runner.run_chunks`) and the episodes
the chunk finished are appended to ``curves.csv``; rerunning the same command
resumes. The run ends when every learner has finished ``episodes`` episodes
(octopus) or after ``env_steps`` steps (half-cheetah).

Seed ``k`` of every setting starts from the same key, so settings differ only
in their step-size rule (common random numbers), and different seeds differ.

The learner axis is sharded over every device (:mod:`acerjax.experiment.sharding`):
the batch is padded to a multiple of the device count with copies of the last
learner, which are dropped from the CSV, the progress bar, the stop condition
and the summary. Learners are independent, so the results do not depend on
the device count (``tests/experiment/test_sharding.py``).

With several processes (``jax.distributed``, see ``docs/scaling.md``) every
process runs ``run_sweep`` alike: the carry is one global array sharded over
every process's devices, each process checkpoints its own shards and logs the
episodes of its own learners to ``{name}_curves.p{k}.csv``, the progress bar
and the stop condition see per-learner counts all-gathered from every process,
and at the end process 0 merges the per-process logs into ``{name}_curves.csv``
(:func:`merge_process_curves`) and writes the figures and the summary
(``tests/experiment/test_multiprocess.py``).
"""

from __future__ import annotations

import dataclasses
import json
import math
import pathlib
import time
from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from acerjax.acer import AcerConfig, hparam_grid, make_learner
from acerjax.analysis import CURVE_COLUMNS, learning_curves, plot_sweep
from acerjax.analysis.curves import read_curves_csv
from acerjax.experiment.csvlog import CsvLogger, merge_logs
from acerjax.experiment.progress import ChunkProgress
from acerjax.experiment.runner import run_chunks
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
        point.
      include_fixed_point: add the fixed-point setting.
      seeds: runs per setting.
      episodes: stop once every learner finished this many episodes (and log
        only those); ``None`` runs ``env_steps`` steps.
      env_steps: the most environment steps per learner.
      chunk_steps: environment steps per jitted chunk (one checkpoint each).
      seed: the base PRNG seed.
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

    def __post_init__(self):
        for field in ("seeds", "env_steps", "chunk_steps"):
            value = getattr(self, field)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ValueError(f"{field} must be an int >= 1, got {value!r}")
        if self.episodes is not None and not (
            isinstance(self.episodes, int) and self.episodes >= 1
        ):
            raise ValueError(f"episodes must be None or an int >= 1: {self.episodes}")
        if self.episodes is not None and self.episodes > self.config.max_episodes:
            raise ValueError(
                f"episodes={self.episodes} exceeds config.max_episodes="
                f"{self.config.max_episodes}"
            )
        if any(not (c > 0) for c in self.constants):
            raise ValueError(f"constants must be positive: {self.constants}")
        if not self.constants and not self.include_fixed_point:
            raise ValueError("constants is empty and include_fixed_point is False")

    @property
    def total_chunks(self) -> int:
        return math.ceil(self.env_steps / self.chunk_steps)

    def fingerprint(self) -> dict:
        """What a checkpoint must have been written under to be resumed."""
        c = self.config
        return {
            "name": self.name,
            "env": type(c.env).__name__,
            "config": {
                f.name: repr(getattr(c, f.name))
                for f in dataclasses.fields(c)
                if f.name not in ("env", "num_env_steps")
            },
            "constants": list(self.constants),
            "include_fixed_point": self.include_fixed_point,
            "seeds": self.seeds,
            "episodes": self.episodes,
            "chunk_steps": self.chunk_steps,
            "seed": self.seed,
        }


@dataclasses.dataclass(frozen=True)
class SweepResult:
    """Paths and timings of a finished sweep.

    ``metrics`` holds the final metrics of the learners ``learners`` (indices
    into ``names``): every learner with one process, this process's own with
    several. ``figures`` is empty on processes other than 0.
    """

    csv_path: pathlib.Path
    figures: list[pathlib.Path]
    names: list[str]
    metrics: dict
    wall_seconds: float
    chunks_run: int
    resumed_from: int | None
    learners: list[int] = dataclasses.field(default_factory=list)


def _episode_rows(names, seed_of, learners, metrics, episodes, *, with_learner):
    """CSV rows of the episodes finished in one chunk by ``learners``.

    Row ``j`` of every ``metrics`` array belongs to learner ``learners[j]``.
    """
    count = np.asarray(metrics["episode/count"])
    start = np.asarray(metrics["episode/count_at_start"])
    tables = {
        k: np.asarray(metrics[f"episode/{k}"])
        for k in ("return", "length", "success", "actor_step_size", "critic_step_size")
    }
    capacity = tables["return"].shape[1]
    rows = []
    for j, i in enumerate(learners):
        stop = min(int(count[j]), capacity, episodes or capacity)
        for e in range(int(start[j]), stop):
            rows.append(
                ({LEARNER: int(i)} if with_learner else {})
                | {
                    "setting": names[i],
                    "seed": seed_of[i],
                    "episode": e,
                    "return": float(tables["return"][j, e]),
                    "length": int(tables["length"][j, e]),
                    "success": bool(tables["success"][j, e]),
                    "actor_step_size": float(tables["actor_step_size"][j, e]),
                    "critic_step_size": float(tables["critic_step_size"][j, e]),
                }
            )
    return rows


_STATS_INPUTS = ("episode/count", "episode/return", "fault/flag", "train/env_steps")


def _stats_inputs(metrics):
    return {k: metrics[k] for k in _STATS_INPUTS}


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
    """Settings every learner of which was frozen by fault isolation.

    Args:
      names: ``[B]`` setting name of each learner.
      fault: ``[B]`` bool, the learner's fault flag.
    """
    by_setting: dict[str, list[bool]] = {}
    for name, f in zip(names, np.asarray(fault), strict=True):
        by_setting.setdefault(name, []).append(bool(f))
    return [name for name, flags in by_setting.items() if all(flags)]


def process_curves_paths(out_dir: str | pathlib.Path, name: str) -> list[pathlib.Path]:
    """The per-process logs ``{name}_curves.p{k}.csv`` in ``out_dir``, by ``k``."""
    found = {}
    for path in pathlib.Path(out_dir).glob(f"{name}_curves.p*.csv"):
        k = path.name[len(f"{name}_curves.p") : -len(".csv")]
        if k.isdigit():
            found[int(k)] = path
    return [found[k] for k in sorted(found)]


def merge_process_curves(
    out_dir: str | pathlib.Path, name: str, processes: int | None = None
) -> pathlib.Path:
    """Merges a multi-process sweep's logs into ``{name}_curves.csv``.

    Each process ``k`` logs the episodes of its own learners to
    ``{name}_curves.p{k}.csv``, with a leading ``learner`` column (the
    learner's index in the batch). The merge orders the rows by chunk, learner
    and episode and drops that column: the table a single process writes, text
    for text. :func:`run_sweep` calls it at the end; call it yourself to look
    at an unfinished run.

    Args:
      out_dir: the sweep's results folder.
      name: the sweep's name (``SweepSpec.name``).
      processes: how many per-process logs there must be (``None``: whatever
        is there).

    Returns:
      The merged file's path.

    Raises:
      ValueError: no per-process logs, or not ``processes`` of them.
    """
    paths = process_curves_paths(out_dir, name)
    if processes is not None and len(paths) != processes:
        raise ValueError(f"expected {processes} per-process logs, found {paths}")
    return merge_logs(
        paths,
        pathlib.Path(out_dir) / f"{name}_curves.csv",
        sort_by=(LEARNER, "episode"),
        drop=(LEARNER,),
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
) -> SweepResult:
    """Runs (or resumes) a sweep and writes its CSV, figures and a summary.

    With several processes, every process calls it alike (same arguments, a
    folder every process sees); it first calls
    :func:`~acerjax.experiment.sharding.maybe_initialize_distributed`, a no-op
    unless the launcher's variables ask for ``jax.distributed``.

    Args:
      spec: the sweep.
      out_dir: results folder: ``{name}_curves.csv``, ``figures/``,
        ``{name}_summary.json`` (and ``{name}_curves.p{k}.csv`` per process
        when there are several).
      ckpt_dir: checkpoint folder (default ``out_dir/checkpoints/{name}``).
      resume: ``False`` refuses to start when checkpoints exist.
      progress: progress bar (``None``: only on a terminal; never on
        processes other than 0).
      smooth: moving-average window (episodes) of the figures.
      devices: the devices the learners are sharded over (default
        ``jax.devices()``, all of them, of every process; one device makes
        sharding a no-op).

    Returns:
      A :class:`SweepResult`.
    """
    maybe_initialize_distributed()
    processes = jax.process_count()
    out = pathlib.Path(out_dir)
    ckpt = pathlib.Path(ckpt_dir) if ckpt_dir else out / "checkpoints" / spec.name
    if not resume and ckpt.exists() and any(ckpt.iterdir()):
        raise FileExistsError(f"{ckpt} holds checkpoints; pass resume=True")
    learner = make_learner(spec.config)
    hparams, names = hparam_grid(
        spec.config.hparams,
        list(spec.constants),
        include_fixed_point=spec.include_fixed_point,
        num_seeds=spec.seeds,
    )
    learner.validate(hparams)
    num = len(names)
    seed_of = [i % spec.seeds for i in range(num)]
    seed_keys = jax.random.split(jax.random.key(spec.seed), spec.seeds)
    keys = seed_keys[jnp.asarray(seed_of)]
    mesh = learner_mesh(devices)
    sharding = learner_sharding(mesh)
    (keys, hparams), _ = pad_learners((keys, hparams), mesh.size)
    num_padded = len(keys)
    # With several processes each builds the same keys and hparams and keeps
    # the rows of its own devices: global arrays.
    keys, hparams = shard_learners((keys, hparams), mesh)
    # Fixed in/out shardings keep the donated carry split over the devices
    # chunk after chunk (and place a restored carry before the first call).
    init = jax.jit(learner.jit_batched_init(), out_shardings=sharding)
    run = jax.jit(
        learner.jit_batched_run(spec.chunk_steps),
        in_shardings=sharding,
        out_shardings=sharding,
        donate_argnums=(0,),
    )
    learner_stats = jax.jit(_learner_stats, out_shardings=sharding)

    def chunk_fn(state):
        # Read before the call: ``run`` donates (and so deletes) its input.
        start = jnp.copy(state.table.count)
        state, metrics = run(state, hparams)
        return state, dict(metrics, **{"episode/count_at_start": start})

    def init_fn():
        return init(keys, hparams)

    def place(carry):
        return shard_learners(carry, mesh)

    view: dict = {}

    def host(metrics):
        # Per chunk: this process's own rows of the metrics (one host copy,
        # for the CSV) and a few numbers of every learner (an all-gather of
        # [B] vectors, for the bar, the stop test and the summary); the
        # padded copies dropped from both.
        if view.get("of") is not metrics:
            rows, local = local_rows(metrics)
            real = rows < num
            view.update(
                of=metrics,
                learners=rows[real].tolist(),
                local=jax.tree.map(lambda x: x[real], local),
                stats=unpad(gather(learner_stats(_stats_inputs(metrics))), num),
            )
        return view

    if processes == 1:
        log = CsvLogger(out / f"{spec.name}_curves.csv", CURVE_COLUMNS)
    else:
        log = CsvLogger(
            out / f"{spec.name}_curves.p{jax.process_index()}.csv",
            (LEARNER, *CURVE_COLUMNS),
        )

    chunk_times = [time.perf_counter()]

    def on_chunk(chunk, carry, metrics):
        chunk_times.append(time.perf_counter())
        v = host(metrics)
        log.append(
            chunk,
            _episode_rows(
                names,
                seed_of,
                v["learners"],
                v["local"],
                spec.episodes,
                with_learner=processes > 1,
            ),
        )

    def stats(metrics):
        s = host(metrics)["stats"]
        count, last = s["count"], s["last_return"]
        return {
            "episodes": int(count.min()),
            "return": float(np.mean(last[count > 0])) if (count > 0).any() else 0.0,
        }

    def done(metrics):
        if spec.episodes is None:
            return False
        s = host(metrics)["stats"]
        return bool(np.all((s["count"] >= spec.episodes) | s["fault"]))

    bar = ChunkProgress(
        env_steps_per_chunk=spec.chunk_steps * num,
        stats_fn=stats,
        enabled=progress if is_primary() else False,
        desc=spec.name,
    )
    config = spec.fingerprint()
    if num_padded != num:
        # The carry's shape holds the padding: a checkpoint resumes only on a
        # device count that pads to the same size (no padding is always alike).
        config["padded_learners"] = num_padded
    if processes > 1:
        # Each process's log holds its own learners' rows: resuming with
        # another process count would leave the logs incomplete.
        config["processes"] = processes
    start = time.perf_counter()
    result = run_chunks(
        chunk_fn,
        init_fn,
        total_chunks=spec.total_chunks,
        ckpt_dir=ckpt,
        config=config,
        on_chunk=on_chunk,
        on_rewind=log.rewind,
        progress=bar,
        stop_when=done,
        place=place,
        sharding=sharding,
    )
    wall = time.perf_counter() - start
    v = host(result.metrics)
    csv_path = out / f"{spec.name}_curves.csv"
    figures = []
    sync_processes("acerjax_sweep_logged")  # every per-process log is complete
    if is_primary():
        if processes > 1:
            merge_process_curves(out, spec.name, processes)
        curves = learning_curves(read_curves_csv(csv_path), smooth=smooth)
        s = v["stats"]
        figures = plot_sweep(
            curves,
            out / "figures",
            prefix=spec.name,
            with_success=spec.episodes is not None,
            diverged=all_faulted(names, s["fault"]),
        )
        summary = {
            "settings": sorted(set(names), key=names.index),
            "learners": num,
            "env_steps_per_learner": int(np.max(s["env_steps"])),
            # Over the learners that ran on (a frozen learner stops counting).
            "episodes_min": int(s["count"][~s["fault"]].min())
            if not np.all(s["fault"])
            else 0,
            "faulted_learners": [
                n for n, f in zip(names, s["fault"], strict=True) if f
            ],
            "wall_seconds_this_process": wall,
            # Host time between chunk commits (the first includes compilation;
            # on a resume the first interval is the restore).
            "chunk_seconds": list(np.diff(chunk_times).round(3)),
            "chunks_run_this_process": result.chunks_run,
            "resumed_from_chunk": result.resumed_from,
            "device": str(mesh.devices.flat[0]),
            "device_count": mesh.size,
            "process_count": processes,
            "padded_learners": num_padded - num,
        }
        (out / f"{spec.name}_summary.json").write_text(json.dumps(summary, indent=1))
    sync_processes("acerjax_sweep_merged")  # the merged CSV exists everywhere
    return SweepResult(
        csv_path=csv_path,
        figures=figures,
        names=names,
        metrics=v["local"],
        wall_seconds=wall,
        chunks_run=result.chunks_run,
        resumed_from=result.resumed_from,
        learners=v["learners"],
    )


def parse_constants(values: Sequence[str]) -> tuple[float, ...]:
    """``["1e-2", "1e-3"]`` → ``(0.01, 0.001)`` (command-line helper)."""
    return tuple(float(v) for v in values)
