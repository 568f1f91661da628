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
from acerjax.experiment.csvlog import CsvLogger
from acerjax.experiment.progress import ChunkProgress
from acerjax.experiment.runner import run_chunks
from acerjax.experiment.sharding import (
    learner_mesh,
    learner_sharding,
    pad_learners,
    shard_learners,
    unpad,
)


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
    """Paths and timings of a finished sweep."""

    csv_path: pathlib.Path
    figures: list[pathlib.Path]
    names: list[str]
    metrics: dict
    wall_seconds: float
    chunks_run: int
    resumed_from: int | None


def _episode_rows(names, seed_of, metrics, chunk_start_count, episodes):
    """CSV rows of the episodes finished in one chunk, all learners."""
    count = np.asarray(metrics["episode/count"])
    tables = {
        k: np.asarray(metrics[f"episode/{k}"])
        for k in ("return", "length", "success", "actor_step_size", "critic_step_size")
    }
    capacity = tables["return"].shape[1]
    rows = []
    for i, name in enumerate(names):
        stop = min(int(count[i]), capacity, episodes or capacity)
        for e in range(int(chunk_start_count[i]), stop):
            rows.append(
                {
                    "setting": name,
                    "seed": seed_of[i],
                    "episode": e,
                    "return": float(tables["return"][i, e]),
                    "length": int(tables["length"][i, e]),
                    "success": bool(tables["success"][i, e]),
                    "actor_step_size": float(tables["actor_step_size"][i, e]),
                    "critic_step_size": float(tables["critic_step_size"][i, e]),
                }
            )
    return rows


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

    Args:
      spec: the sweep.
      out_dir: results folder: ``{name}_curves.csv``, ``figures/``,
        ``{name}_summary.json``.
      ckpt_dir: checkpoint folder (default ``out_dir/checkpoints/{name}``).
      resume: ``False`` refuses to start when checkpoints exist.
      progress: progress bar (``None``: only on a terminal).
      smooth: moving-average window (episodes) of the figures.
      devices: the devices the learners are sharded over (default
        ``jax.devices()``, all of them; one device makes sharding a no-op).

    Returns:
      A :class:`SweepResult`.
    """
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
    if jax.process_count() > 1:
        # The checkpoint writer gathers the whole carry onto one host
        # (``jax.device_get``), which a multi-process array does not allow.
        raise NotImplementedError(
            "run_sweep does not yet save multi-process checkpoints; see docs/scaling.md"
        )
    num = len(names)
    seed_of = [i % spec.seeds for i in range(num)]
    seed_keys = jax.random.split(jax.random.key(spec.seed), spec.seeds)
    keys = seed_keys[jnp.asarray(seed_of)]
    mesh = learner_mesh(devices)
    sharding = learner_sharding(mesh)
    (keys, hparams), _ = pad_learners((keys, hparams), mesh.size)
    num_padded = len(keys)
    keys, hparams = shard_learners((keys, hparams), mesh)
    init = learner.jit_batched_init()
    # Fixed in/out shardings keep the donated carry split over the devices
    # chunk after chunk (and place a restored carry before the first call).
    run = jax.jit(
        learner.jit_batched_run(spec.chunk_steps),
        in_shardings=sharding,
        out_shardings=sharding,
        donate_argnums=(0,),
    )

    def chunk_fn(state):
        # Read before the call: ``run`` donates (and so deletes) its input.
        start = jnp.copy(state.table.count)
        state, metrics = run(state, hparams)
        return state, dict(metrics, **{"episode/count_at_start": start})

    def init_fn():
        return init(keys, hparams)

    def place(carry):
        return shard_learners(carry, mesh)

    host_copy: dict = {}

    def real(metrics):
        # One host transfer per chunk, shared by the CSV, the progress bar
        # and the stop test; then the padded copies are dropped.
        if host_copy.get("of") is not metrics:
            host_copy.update(of=metrics, real=unpad(jax.device_get(metrics), num))
        return host_copy["real"]

    log = CsvLogger(out / f"{spec.name}_curves.csv", CURVE_COLUMNS)

    chunk_times = [time.perf_counter()]

    def on_chunk(chunk, carry, metrics):
        chunk_times.append(time.perf_counter())
        metrics = real(metrics)
        log.append(
            chunk,
            _episode_rows(
                names,
                seed_of,
                metrics,
                metrics["episode/count_at_start"],
                spec.episodes,
            ),
        )

    def stats(metrics):
        metrics = real(metrics)
        count = np.asarray(metrics["episode/count"])
        ret = np.asarray(metrics["episode/return"])
        last = ret[np.arange(num), np.clip(count - 1, 0, ret.shape[1] - 1)]
        return {
            "episodes": int(count.min()),
            "return": float(np.mean(last[count > 0])) if (count > 0).any() else 0.0,
        }

    def done(metrics):
        if spec.episodes is None:
            return False
        metrics = real(metrics)
        finished = np.asarray(metrics["episode/count"]) >= spec.episodes
        frozen = np.asarray(metrics["fault/flag"])
        return bool(np.all(finished | frozen))

    bar = ChunkProgress(
        env_steps_per_chunk=spec.chunk_steps * num,
        stats_fn=stats,
        enabled=progress,
        desc=spec.name,
    )
    config = spec.fingerprint()
    if num_padded != num:
        # The carry's shape holds the padding: a checkpoint resumes only on a
        # device count that pads to the same size (no padding is always alike).
        config["padded_learners"] = num_padded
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
    )
    wall = time.perf_counter() - start
    curves = learning_curves(read_curves_csv(log.path), smooth=smooth)
    figures = plot_sweep(
        curves,
        out / "figures",
        prefix=spec.name,
        with_success=spec.episodes is not None,
    )
    metrics = real(result.metrics)
    summary = {
        "settings": sorted(set(names), key=names.index),
        "learners": num,
        "env_steps_per_learner": int(np.max(metrics["train/env_steps"])),
        "episodes_min": int(np.min(metrics["episode/count"])),
        "faulted_learners": [
            n for n, f in zip(names, metrics["fault/flag"], strict=True) if f
        ],
        "wall_seconds_this_process": wall,
        # Host time between chunk commits (the first includes compilation;
        # on a resume the first interval is the restore).
        "chunk_seconds": list(np.diff(chunk_times).round(3)),
        "chunks_run_this_process": result.chunks_run,
        "resumed_from_chunk": result.resumed_from,
        "device": str(mesh.devices.flat[0]),
        "device_count": mesh.size,
        "padded_learners": num_padded - num,
    }
    (out / f"{spec.name}_summary.json").write_text(json.dumps(summary, indent=1))
    return SweepResult(
        csv_path=log.path,
        figures=figures,
        names=names,
        metrics=metrics,
        wall_seconds=wall,
        chunks_run=result.chunks_run,
        resumed_from=result.resumed_from,
    )


def parse_constants(values: Sequence[str]) -> tuple[float, ...]:
    """``["1e-2", "1e-3"]`` → ``(0.01, 0.001)`` (command-line helper)."""
    return tuple(float(v) for v in values)
