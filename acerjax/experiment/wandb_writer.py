"""Weights & Biases logging of a sweep: one run, the learners as grouped series.

Learner ``(setting, k)`` logs ``{setting}/seed{k}/{metric}`` for each metric
of :data:`~acerjax.experiment.writers.METRICS` against its own x-axis
``{setting}/seed{k}/episode`` (so W&B's sections group the learners by
setting); the sweep logs ``sweep/env_steps_per_second`` and
``sweep/chunk_seconds`` against ``sweep/chunk``. ``WANDB_MODE=offline`` writes
the run under ``{out}/wandb/`` with no network (``wandb sync`` uploads it).

Each point has a fixed W&B step: its row's place in the CSV plus its chunk
(chunk ``c``'s throughput follows its rows). A resume reopens the same run
(its id is kept in ``{out}/{name}_wandb_id``) and skips every step that the
run's local files already hold, so a point is logged once however often the
run was interrupted.
"""

from __future__ import annotations

import json
import os
import pathlib
import secrets
import struct
import zlib
from collections.abc import Iterator, Mapping, Sequence
from typing import Any

from acerjax.experiment.writers import METRICS, require

# The framing of W&B's run file (``run-{id}.wandb``): LevelDB's log format
# under a 7-byte header.
_HEADER = struct.Struct("<4sHB")  # b":W&B", magic 0xBEE1, version 0
_RECORD = struct.Struct("<IHB")  # CRC-32 of type and data, length, type
_BLOCK = 32768
_FULL, _FIRST, _MIDDLE, _LAST = 1, 2, 3, 4


def series(setting: str, seed: int | str) -> str:
    """The key prefix of one learner: ``"{setting}/seed{seed}"``."""
    return f"{setting}/seed{int(seed)}"


class WandbWriter:
    """Logs a sweep's rows to W&B project ``project`` as one run.

    Args:
      project: the W&B project.
      out_dir: the sweep's results folder (holds the run id and ``wandb/``).
      name: the sweep's name (the run's name, and the id file's prefix).
      config: the run's config shown in W&B (e.g. the sweep's description).

    Raises:
      ImportError: wandb is missing (naming the ``[wandb]`` extra).
    """

    def __init__(
        self,
        project: str,
        *,
        out_dir: str | os.PathLike,
        name: str,
        config: Mapping[str, Any] | None = None,
    ):
        self._wandb = require("wandb")
        self.project, self.name, self.config = project, name, dict(config or {})
        self.out_dir = pathlib.Path(out_dir)
        self.id_path = self.out_dir / f"{name}_wandb_id"
        self._run = None
        self._series: set[str] = set()
        self._next_step = 0
        self._logged_below = 0  # steps < this are already in the run's files

    @property
    def run_id(self) -> str:
        """The run's id: made on the first start, read back on a resume."""
        if not self.id_path.exists():
            self.out_dir.mkdir(parents=True, exist_ok=True)
            self.id_path.write_text(secrets.token_hex(6) + "\n")  # W&B: [a-z0-9]
        return self.id_path.read_text().strip()

    def run_files(self) -> list[pathlib.Path]:
        """The local files of this run, one per session, oldest first."""
        run_id = self.run_id
        found = (self.out_dir / "wandb").glob(f"*-{run_id}/run-{run_id}.wandb")
        return sorted(found, key=lambda p: p.parent.name.split("-")[-2])

    def rewind(self, next_chunk: int, kept: Sequence[Mapping[str, Any]]) -> None:
        """Opens (or reopens) the run; the next point's step follows ``kept``."""
        # Steps already in the files of earlier sessions are not sent again.
        logged = [s for path in self.run_files() for s in history_steps(path)]
        self._logged_below = max(logged, default=-1) + 1
        self._next_step = len(kept) + int(next_chunk)
        if self._run is None:
            self._run = self._wandb.init(
                project=self.project,
                id=self.run_id,
                name=self.name,
                dir=str(self.out_dir),
                config=self.config,
                resume="allow",
            )
            self._run.define_metric("sweep/*", step_metric="sweep/chunk")

    def write(
        self,
        chunk: int,
        rows: Sequence[Mapping[str, Any]],
        throughput: Mapping[str, float] | None,
    ) -> None:
        """Logs each row, then the chunk's throughput (one W&B step each)."""
        for r in rows:
            prefix = series(r["setting"], r["seed"])
            if prefix not in self._series:
                self._run.define_metric(f"{prefix}/*", step_metric=f"{prefix}/episode")
                self._series.add(prefix)
            point = {f"{prefix}/{m}": _number(r[m]) for m in METRICS}
            self._log(point | {f"{prefix}/episode": int(r["episode"])})
        point = {f"sweep/{k}": float(v) for k, v in (throughput or {}).items()}
        self._log(point | {"sweep/chunk": int(chunk)} if point else None)

    def _log(self, point: Mapping[str, Any] | None) -> None:
        step, self._next_step = self._next_step, self._next_step + 1
        if point is not None and step >= self._logged_below:
            self._run.log(dict(point), step=step)

    def close(self) -> None:
        """Finishes the run (its files are complete once this returns)."""
        if self._run is not None:
            self._run.finish()
            self._run = None


def _number(value: Any) -> float | int:
    return int(value) if isinstance(value, bool) else float(value)


def read_run_file(path: str | os.PathLike) -> Iterator[bytes]:
    """The records of a W&B run file (serialized ``wandb_internal_pb2.Record``).

    Stops at a torn or corrupt record (a killed session's last one).

    Raises:
      ValueError: the file does not start with W&B's header.
    """
    data = pathlib.Path(path).read_bytes()
    ident, magic, _ = _HEADER.unpack_from(data) if len(data) >= 7 else (b"", 0, 0)
    if ident != b":W&B" or magic != 0xBEE1:
        raise ValueError(f"{path} is not a W&B run file")
    pos, parts = _HEADER.size, []
    while pos + _RECORD.size <= len(data):
        left = _BLOCK - pos % _BLOCK
        if left < _RECORD.size:  # a block's tail too short for a header: padding
            pos += left
            continue
        crc, length, kind = _RECORD.unpack_from(data, pos)
        body = data[pos + _RECORD.size : pos + _RECORD.size + length]
        if kind == 0 or len(body) < length:
            return
        if zlib.crc32(body, zlib.crc32(bytes([kind]))) != crc:
            return
        pos += _RECORD.size + length
        if kind == _FULL:
            yield body
        elif kind == _FIRST:
            parts = [body]
        elif kind == _MIDDLE:
            parts.append(body)
        elif kind == _LAST:
            yield b"".join([*parts, body])


def read_history(path: str | os.PathLike) -> list[dict[str, Any]]:
    """The history rows (``wandb.log`` calls) of a W&B run file, as dicts."""
    from wandb.proto import wandb_internal_pb2

    rows = []
    for data in read_run_file(path):
        record = wandb_internal_pb2.Record()
        record.ParseFromString(data)
        if record.WhichOneof("record_type") == "history":
            rows.append(
                {
                    item.key or "/".join(item.nested_key): json.loads(item.value_json)
                    for item in record.history.item
                }
            )
    return rows


def history_steps(path: str | os.PathLike) -> list[int]:
    """The W&B steps a run file holds."""
    return [int(row["_step"]) for row in read_history(path)]
