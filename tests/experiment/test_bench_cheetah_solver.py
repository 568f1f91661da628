"""experiments/bench_cheetah_solver.py: the C engine, one thread and two, tiny.

Speed rows of both C backends at two batch sizes, and the fidelity rows,
which must agree exactly: the threaded engine runs the same physics.
"""

import importlib.util
import json
import pathlib

import pytest

REPO = pathlib.Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def bench():
    path = REPO / "experiments" / "bench_cheetah_solver.py"
    spec = importlib.util.spec_from_file_location("bench_cheetah_solver", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_c_threads_rows_are_timed_and_match_the_c_engine(bench, tmp_path):
    out = tmp_path / "bench.json"
    argv = ["--backends", "c", "c_threads", "--threads", "2", "--settings", "default"]
    argv += ["--batches", "1", "3", "--steps", "2", "--repeats", "1"]
    argv += ["--episodes", "2", "--episode", "3", "--cache", "", "--json", str(out)]
    result = bench.main(argv)
    assert json.loads(out.read_text())["speed"] == result["speed"]
    rows = {(r["backend"], r["batch"]): r for r in result["speed"]}
    assert set(rows) == {(b, n) for b in ("c", "c_threads") for n in (1, 3)}
    for (backend, _), row in rows.items():
        assert row["threads"] == (2 if backend == "c_threads" else 1)
        assert row["step_ms"] > 0 and row["host_step_ms"] > 0
        assert row["mujoco_step_ms"] == pytest.approx(row["step_ms"] / 2)  # paper
    (c_row,), (threaded_row,) = (
        [r for r in result["fidelity"] if r["backend"] == b] for b in ("c", "c_threads")
    )
    assert {k: v for k, v in c_row.items() if k != "backend"} == {
        k: v for k, v in threaded_row.items() if k != "backend"
    }
    assert c_row["setting"] == "default+noise" and result["skipped"] == []


def test_threads_must_be_positive(bench):
    with pytest.raises(SystemExit):
        bench.main(["--backends", "c_threads", "--threads", "0", "--cache", ""])
