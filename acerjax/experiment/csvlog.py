"""A resumable CSV metrics log: fixed columns, rows tagged with their chunk.

Every row carries the chunk that produced it in a leading ``chunk`` column, so
that a resumed run can :meth:`CsvLogger.rewind` the file to the chunks its
checkpoint covers and re-log the rest: an interrupted-then-resumed run leaves
the same bytes as an uninterrupted one. Floats are written as the shortest
text that reads back to the same value of their dtype. :func:`merge_logs`
joins per-process logs into the table one process writes.
"""

from __future__ import annotations

import csv
import io
import os
import pathlib
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

CHUNK = "chunk"


class CsvLogger:
    """Appends metric rows to a CSV file with a fixed header.

    Example:
      >>> import tempfile
      >>> path = pathlib.Path(tempfile.mkdtemp()) / "log.csv"
      >>> log = CsvLogger(path, ["learner", "return"])
      >>> log.rewind(0)
      >>> log.append(0, [{"learner": 0, "return": 1.5}, {"learner": 1, "return": 2}])
      >>> log.append(1, [{"learner": 0, "return": 0.25}, {"learner": 1, "return": 3}])
      >>> log.rewind(1)  # e.g. resuming from the checkpoint of chunk 0
      >>> print(path.read_text(), end="")
      chunk,learner,return
      0,0,1.5
      0,1,2
    """

    def __init__(self, path: str | os.PathLike, columns: Sequence[str]):
        """A log at ``path`` of ``columns`` (``"chunk"`` is prepended).

        Nothing is written until :meth:`rewind` or :meth:`append`.

        Raises:
          ValueError: ``columns`` is empty, has duplicates, or names ``"chunk"``.
        """
        columns = tuple(columns)
        if not columns:
            raise ValueError("columns must not be empty")
        if len(set(columns)) != len(columns):
            raise ValueError(f"columns has duplicates: {columns}")
        if CHUNK in columns:
            raise ValueError(f"columns must not contain {CHUNK!r}; it is added")
        self.path = pathlib.Path(path)
        self.columns = columns
        self.header = (CHUNK, *columns)
        self._checked = False

    def rewind(self, next_chunk: int) -> None:
        """Drops every row of chunks >= ``next_chunk`` (and any torn last line).

        Creates the file with its header if it does not exist; the rewrite is
        atomic. ``next_chunk``: the first chunk that will be logged again.

        Raises:
          ValueError: the existing file has a different header.
        """
        rows = _read_table(self.path, self.header)[1] if self.path.exists() else []
        _write_atomic(
            self.path, self.header, [r for r in rows if int(r[0]) < next_chunk]
        )
        self._checked = True

    def append(self, chunk: int, rows: Sequence[Mapping[str, Any]]) -> None:
        """Appends the rows of one chunk and flushes them to disk.

        ``rows`` are dicts with exactly the logger's columns as keys; values
        are numbers, strings, booleans or 0-d arrays.

        Raises:
          ValueError: a row has missing or extra keys, or a non-scalar value;
            the existing file has a different header.
        """
        lines = [[str(int(chunk)), *self._format_row(row)] for row in rows]
        exists = self.path.exists() and self.path.stat().st_size > 0
        if exists and not self._checked:
            _read_table(self.path, self.header)  # checks the header
        self._checked = True
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with open(self.path, "a", newline="") as f:
            writer = csv.writer(f, lineterminator="\n")
            writer.writerows(lines if exists else [self.header, *lines])
            f.flush()
            os.fsync(f.fileno())

    def _format_row(self, row: Mapping[str, Any]) -> list[str]:
        if set(row) != set(self.columns):
            missing = [c for c in self.columns if c not in row]
            extra = [k for k in row if k not in self.columns]
            raise ValueError(f"row has missing columns {missing}, extra {extra}")
        return [_format_value(row[c], c) for c in self.columns]


def merge_logs(
    paths: Sequence[str | os.PathLike],
    out_path: str | os.PathLike,
    *,
    sort_by: Sequence[str],
    drop: Sequence[str] = (),
) -> pathlib.Path:
    """Merges logs with the same header into one, ordered by chunk then ``sort_by``.

    Cells are copied as text (the merged file holds the parts' bytes); rows
    that tie keep the order of ``paths``, then of the file; a torn last line
    is dropped; ``drop`` columns are left out; the write is atomic.

    Returns:
      ``out_path``.

    Raises:
      ValueError: no paths, headers that differ, or unknown columns.

    Example:
      >>> import tempfile
      >>> d = pathlib.Path(tempfile.mkdtemp())
      >>> for k, rows in enumerate(([0, 2], [1])):
      ...     log = CsvLogger(d / f"p{k}.csv", ["learner", "x"])
      ...     log.append(0, [{"learner": i, "x": 0.5 * i} for i in rows])
      >>> _ = merge_logs([d / "p0.csv", d / "p1.csv"], d / "all.csv",
      ...                sort_by=["learner"], drop=["learner"])
      >>> print((d / "all.csv").read_text(), end="")
      chunk,x
      0,0.0
      0,0.5
      0,1.0
    """
    if not paths:
        raise ValueError("merge_logs needs at least one file")
    header, rows = _read_table(paths[0])
    for path in paths[1:]:
        rows += _read_table(path, header)[1]
    unknown = [c for c in (CHUNK, *sort_by, *drop) if c not in header]
    if unknown:
        raise ValueError(f"columns {unknown} are not in {list(header)}")
    keys = [header.index(c) for c in (CHUNK, *sort_by)]
    rows.sort(key=lambda r: [int(r[i]) for i in keys])
    kept = [i for i, c in enumerate(header) if c not in drop]
    out = pathlib.Path(out_path)
    _write_atomic(out, [header[i] for i in kept], [[r[i] for i in kept] for r in rows])
    return out


def _read_table(
    path: str | os.PathLike, header: Sequence[str] | None = None
) -> tuple[tuple[str, ...], list[list[str]]]:
    """A log's header and rows, without a torn last line (a kill during append).

    Raises:
      ValueError: the file has not ``header`` (or, if ``None``, no header).
    """
    text = pathlib.Path(path).read_text()
    records = list(csv.reader(io.StringIO(text[: text.rfind("\n") + 1])))
    if not records:  # empty, or a torn header
        if header is None:
            raise ValueError(f"{path} has no header")
        return tuple(header), []
    if header is not None and tuple(records[0]) != tuple(header):
        raise ValueError(f"{path} has columns {records[0]}, expected {list(header)}")
    return tuple(records[0]), [r for r in records[1:] if len(r) == len(records[0])]


def _write_atomic(path: pathlib.Path, header: Sequence[str], rows: list) -> None:
    """Writes a CSV file by renaming a complete temporary file over it."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    with open(tmp, "w", newline="") as f:
        csv.writer(f, lineterminator="\n").writerows([header, *rows])
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def _format_value(value: Any, column: str) -> str:
    if hasattr(value, "shape") and hasattr(value, "dtype"):
        arr = np.asarray(value)
        if arr.shape != ():
            raise ValueError(f"column {column!r}: value has shape {arr.shape}")
        if arr.dtype.itemsize < 4 and arr.dtype.kind in "fV":
            arr = arr.astype(np.float32)  # bfloat16/float16: exact in float32
        if np.issubdtype(arr.dtype, np.floating):
            # NumPy prints the shortest text that reads back to the same value
            # of *its* dtype: 0.1 for float32(0.1), not 0.10000000149011612.
            return str(arr[()])
        value = arr.item()
    if isinstance(value, bool | int | str):
        return str(value)
    if isinstance(value, float):
        return repr(value)
    raise ValueError(f"column {column!r}: cannot log a {type(value).__name__}")
