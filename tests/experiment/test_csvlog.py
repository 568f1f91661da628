"""The resumable CSV log: fixed header, exact values, rewinding."""

import csv

import jax.numpy as jnp
import numpy as np
import pytest

from acerjax.experiment import CsvLogger


def _rows(chunk: int) -> list[dict]:
    return [{"learner": i, "ret": float(chunk * 10 + i), "tag": "a,b"} for i in (0, 1)]


def _read(path) -> list[list[str]]:
    with open(path, newline="") as f:
        return list(csv.reader(f))


def test_header_is_written_once(tmp_path):
    path = tmp_path / "log.csv"
    log = CsvLogger(path, ["learner", "ret", "tag"])
    for chunk in range(3):
        log.append(chunk, _rows(chunk))
    # A new logger on the same file (a new process) keeps appending.
    CsvLogger(path, ["learner", "ret", "tag"]).append(3, _rows(3))
    records = _read(path)
    assert records[0] == ["chunk", "learner", "ret", "tag"]
    assert records.count(records[0]) == 1
    assert len(records) == 1 + 4 * 2
    assert records[-1] == ["3", "1", "31.0", "a,b"]  # the comma survives quoting


def test_rewind_keeps_earlier_chunks_only(tmp_path):
    path = tmp_path / "log.csv"
    log = CsvLogger(path, ["learner", "ret", "tag"])
    for chunk in range(4):
        log.append(chunk, _rows(chunk))
    before = path.read_text()
    log.rewind(2)
    assert [r[0] for r in _read(path)[1:]] == ["0", "0", "1", "1"]
    for chunk in (2, 3):
        log.append(chunk, _rows(chunk))
    assert path.read_text() == before  # re-logging gives the same bytes
    log.rewind(0)
    assert path.read_text() == "chunk,learner,ret,tag\n"


def test_rewind_drops_a_torn_last_line(tmp_path):
    path = tmp_path / "log.csv"
    log = CsvLogger(path, ["learner", "ret", "tag"])
    log.append(0, _rows(0))
    with open(path, "a") as f:
        f.write("1,0,10.")  # what a kill in the middle of a write leaves
    log.rewind(5)
    assert [r[0] for r in _read(path)[1:]] == ["0", "0"]


def test_rewind_creates_the_file(tmp_path):
    path = tmp_path / "sub" / "log.csv"
    CsvLogger(path, ["x"]).rewind(3)
    assert path.read_text() == "chunk,x\n"


def test_values_are_exact_and_short(tmp_path):
    path = tmp_path / "log.csv"
    log = CsvLogger(path, ["f32", "bf16", "f64", "i", "b", "py"])
    row = {
        "f32": jnp.float32(0.1),
        "bf16": jnp.asarray(0.1, jnp.bfloat16),
        "f64": np.float64(1 / 3),
        "i": jnp.asarray(7, jnp.int32),
        "b": np.bool_(True),
        "py": 2.5,
    }
    log.append(0, [row])
    values = _read(path)[1]
    # Expected strings: the shortest decimal that parses back to the same
    # float32 (0.1), bfloat16 0.1 is 0.100097656 exactly in float32, and
    # Python's repr for doubles.
    assert values == ["0", "0.1", "0.100097656", repr(1 / 3), "7", "True", "2.5"]
    assert np.float32(values[1]) == np.float32(0.1)
    assert np.float32(values[2]) == np.asarray(0.1, jnp.bfloat16).astype(np.float32)


def test_bad_rows_and_headers_are_refused(tmp_path):
    path = tmp_path / "log.csv"
    log = CsvLogger(path, ["a", "b"])
    with pytest.raises(ValueError, match=r"missing columns \['b'\], extra \['c'\]"):
        log.append(0, [{"a": 1, "c": 2}])
    with pytest.raises(ValueError, match="shape"):
        log.append(0, [{"a": 1, "b": np.zeros(2)}])
    log.append(0, [{"a": 1, "b": 2}])
    with pytest.raises(ValueError, match="has columns"):
        CsvLogger(path, ["a", "z"]).append(1, [{"a": 1, "z": 2}])
    with pytest.raises(ValueError, match="has columns"):
        CsvLogger(path, ["a", "z"]).rewind(0)
    with pytest.raises(ValueError, match="chunk"):
        CsvLogger(path, ["chunk"])
    with pytest.raises(ValueError, match="duplicates"):
        CsvLogger(path, ["a", "a"])
