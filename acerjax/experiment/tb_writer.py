"""TensorBoard event files of a sweep: one run per learner, rewound on resume.

``DIR/{setting}/seed{k}/`` holds learner ``(setting, k)``'s run: at step
``episode`` the scalars ``episode/return``, ``episode/length``,
``episode/reward_per_step``, ``episode/success`` (0 or 1),
``episode/actor_step_size`` and ``episode/critic_step_size``. ``DIR/sweep/``
holds ``sweep/env_steps_per_second`` and ``sweep/chunk_seconds`` at step
``chunk``. View them with ``tensorboard --logdir DIR``.

Each run is one event file that is appended to, chunk by chunk, and flushed
to disk. A resume rewrites it without the points of the chunks to be
replayed (the CSV's kept rows say where each learner's episodes stop), so the
files hold each point once whatever reader looks at them; TensorBoard's own
``purge_step`` would leave the duplicates in the file for the reader to hide.
Written with tensorboardX's protocol buffers (no TensorFlow).
"""

from __future__ import annotations

import os
import pathlib
import struct
import time
from collections.abc import Iterator, Mapping, Sequence
from typing import Any

from acerjax.experiment.writers import METRICS, require

EVENT_FILE = "events.out.tfevents.acerjax"  # TensorBoard reads *tfevents*
SWEEP_RUN = "sweep"
OWNER_FILE = "acerjax_sweep.txt"


def run_name(setting: str, seed: int | str) -> str:
    """The TensorBoard run of one learner: ``"{setting}/seed{seed}"``."""
    return f"{setting}/seed{int(seed)}"


class TensorBoardWriter:
    """Writes a sweep's rows as TensorBoard scalars under ``log_dir``.

    Args:
      log_dir: the folder of this sweep's runs (one sweep per folder).
      owner: names the sweep that owns ``log_dir`` (e.g. its CSV's path),
        kept in ``log_dir/OWNER_FILE``: a rewind refuses a folder another
        sweep owns rather than cut that sweep's runs.

    Raises:
      ImportError: tensorboardX is missing (naming the ``[tensorboard]`` extra).
    """

    def __init__(self, log_dir: str | os.PathLike, *, owner: str | None = None):
        require("tensorboard")
        from tensorboardX.proto import event_pb2, summary_pb2

        self._event_pb2, self._summary_pb2 = event_pb2, summary_pb2
        self.log_dir = pathlib.Path(log_dir)
        self.owner = owner

    def rewind(self, next_chunk: int, kept: Sequence[Mapping[str, Any]]) -> None:
        """Drops every point of chunks >= ``next_chunk`` from the event files.

        Raises:
          ValueError: ``log_dir`` belongs to another sweep (another ``owner``).
        """
        if self.owner is not None:
            self._claim()
        cut = {SWEEP_RUN: int(next_chunk)}  # run -> first step to drop
        for r in kept:
            run = run_name(r["setting"], r["seed"])
            cut[run] = max(cut.get(run, 0), int(r["episode"]) + 1)
        for path in sorted(self.log_dir.rglob(EVENT_FILE)):
            run = path.parent.relative_to(self.log_dir).as_posix()
            stop = cut.get(run, 0)
            events = [
                e.SerializeToString()
                for e in self._read(path)
                if e.HasField("summary") and e.step < stop
            ]
            _write_atomic(path, [self._header(), *events])

    def write(
        self,
        chunk: int,
        rows: Sequence[Mapping[str, Any]],
        throughput: Mapping[str, float] | None,
    ) -> None:
        """Appends one event per row (all its scalars) and the throughput."""
        now = time.time()
        by_run: dict[str, list[bytes]] = {}
        for r in rows:
            values = {f"episode/{m}": float(r[m]) for m in METRICS}
            event = self._event(now, int(r["episode"]), values)
            by_run.setdefault(run_name(r["setting"], r["seed"]), []).append(event)
        if throughput is not None:
            values = {f"sweep/{k}": float(v) for k, v in throughput.items()}
            by_run[SWEEP_RUN] = [self._event(now, int(chunk), values)]
        for run, events in by_run.items():
            self._append(self.log_dir / run / EVENT_FILE, events)

    def close(self) -> None:
        """Nothing stays open between chunks."""

    def _claim(self) -> None:
        path = self.log_dir / OWNER_FILE
        if path.exists() and (found := path.read_text().strip()) != self.owner:
            raise ValueError(
                f"{self.log_dir} holds the TensorBoard runs of {found}; give "
                f"{self.owner} a folder of its own"
            )
        self.log_dir.mkdir(parents=True, exist_ok=True)
        path.write_text(self.owner + "\n")

    def _event(self, wall_time: float, step: int, values: Mapping[str, float]):
        summary = self._summary_pb2.Summary(
            value=[
                self._summary_pb2.Summary.Value(tag=tag, simple_value=v)
                for tag, v in values.items()
            ]
        )
        event = self._event_pb2.Event(wall_time=wall_time, step=step, summary=summary)
        return event.SerializeToString()

    def _header(self) -> bytes:
        event = self._event_pb2.Event(
            wall_time=time.time(), file_version="brain.Event:2"
        )
        return event.SerializeToString()

    def _append(self, path: pathlib.Path, events: list[bytes]) -> None:
        if not path.exists():
            path.parent.mkdir(parents=True, exist_ok=True)
            events = [self._header(), *events]
        with open(path, "ab") as f:
            f.write(b"".join(_record(e) for e in events))
            f.flush()
            os.fsync(f.fileno())

    def _read(self, path: pathlib.Path) -> list:
        events = []
        for data in read_records(path):
            event = self._event_pb2.Event()
            event.ParseFromString(data)
            events.append(event)
        return events


def _masked_crc(data: bytes) -> int:
    from tensorboardX.record_writer import masked_crc32c

    return masked_crc32c(data)


def _record(data: bytes) -> bytes:
    """One TFRecord: length, its masked CRC-32C, the data, the data's CRC."""
    header = struct.pack("<Q", len(data))
    return (
        header
        + struct.pack("<I", _masked_crc(header))
        + data
        + struct.pack("<I", _masked_crc(data))
    )


def read_records(path: str | os.PathLike) -> Iterator[bytes]:
    """The records of a TFRecord file, stopping at a torn or corrupt one.

    A kill while a chunk was appended leaves a torn last record; the resume
    rewrites the file without it.
    """
    data = pathlib.Path(path).read_bytes()
    pos = 0
    while pos + 12 <= len(data):
        header = data[pos : pos + 8]
        (length,) = struct.unpack("<Q", header)
        (header_crc,) = struct.unpack("<I", data[pos + 8 : pos + 12])
        end = pos + 12 + length + 4
        if header_crc != _masked_crc(header) or end > len(data):
            return
        body = data[pos + 12 : pos + 12 + length]
        if struct.unpack("<I", data[end - 4 : end])[0] != _masked_crc(body):
            return
        yield body
        pos = end


def _write_atomic(path: pathlib.Path, events: list[bytes]) -> None:
    # No "tfevents" in the temporary name: TensorBoard would read a leftover.
    tmp = path.with_name(f".rewind.tmp-{os.getpid()}")
    with open(tmp, "wb") as f:
        f.write(b"".join(_record(e) for e in events))
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
