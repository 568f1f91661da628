"""The learner-scaling benchmark script: a one-row CPU smoke run and its JSON."""

import importlib.util
import json
import pathlib

import pytest

REPO = pathlib.Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def bench():
    path = REPO / "experiments" / "bench_learner_scaling.py"
    spec = importlib.util.spec_from_file_location("bench_learner_scaling", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_a_cpu_row_is_timed_and_written(bench, tmp_path):
    out = tmp_path / "scaling.json"
    argv = ["--impls", "xla", "--chunk-steps", "2", "--comp-steps", "2"]
    bench.main([*argv, "--learners", "2", "--repeats", "1", "--json", str(out)])
    result = json.loads(out.read_text())
    assert result["backend"] == "cpu" and result["preset"] == "octopus"
    (row,) = result["rows"]
    assert row["learners"] == 2 and row["replay_impl"] == "xla"
    assert row["ms_per_env_step"] > 0 and row["faulted_learners"] == 0
    assert row["us_per_learner_step"] == pytest.approx(1e3 * row["ms_per_env_step"] / 2)


def test_nothing_starts_after_the_deadline(bench, tmp_path):
    out = tmp_path / "scaling.json"
    bench.main(["--learners", "1", "500", "--deadline", "0", "--json", str(out)])
    result = json.loads(out.read_text())
    assert result["rows"] == [] and result["stopped_at_deadline"]
