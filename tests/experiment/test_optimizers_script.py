"""experiments/optimizers.py: the one-program optax family, and resume.

Runs the script in-process at a toy budget (1 seed, 1 episode, 1 replay step
per environment step): the mixed optax family (Adam grid and the five
learning-rate-free methods as one ``OptaxMixtureRule`` program), then the
same command again, which must resume from the checkpoint and reproduce the
summary exactly.
"""

import csv
import importlib.util
import pathlib
import sys

import pytest

from acerjax.acer import OptaxMixtureRule, OptaxRule

SCRIPT = pathlib.Path(__file__).resolve().parents[2] / "experiments" / "optimizers.py"


@pytest.fixture(scope="module")
def optimizers():
    spec = importlib.util.spec_from_file_location("optimizers_script", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up
    spec.loader.exec_module(module)
    return module


def test_mixed_families_put_every_optax_setting_in_one_program(optimizers):
    separate = optimizers.families((1e-2, 1e-3), (1e-3, 1e-4))
    mixed = optimizers.families((1e-2, 1e-3), (1e-3, 1e-4), mixed=True)
    assert [f.name for f in mixed] == ["paper", "optax"]
    assert mixed[0] == separate[0]
    rule = mixed[1].rule
    assert isinstance(rule, OptaxMixtureRule)
    # Same settings as the separate programs, each pointing at its method.
    flat = [s for f in separate[1:] for s in f.settings]
    assert [(s.label, s.learning_rate) for s in mixed[1].settings] == [
        (s.label, s.learning_rate) for s in flat
    ]
    assert all(isinstance(f.rule, OptaxRule) for f in separate[1:])
    for s in mixed[1].settings:
        assert rule.names[s.rule_index] == s.method


def _summary(path):
    with open(path / "summary.csv", newline="") as f:
        return list(csv.DictReader(f))


def test_mixed_optax_program_runs_and_resumes(optimizers, tmp_path):
    argv = [
        "--methods",
        "optax",
        "--programs",
        "mixed",
        "--seeds",
        "1",
        "--episodes",
        "1",
        "--comp-steps",
        "1",
        "--chunk-steps",
        "300",
        "--out",
        str(tmp_path),
    ]
    optimizers.main(argv)
    first = _summary(tmp_path)
    assert [r["method"] for r in first] == [
        "adam",
        "adam",
        "adam",
        "adam",
        "prodigy",
        "dog",
        "mechanize_sgd",
        "schedule_free_sgd",
        "schedule_free_adamw",
    ]
    assert first[0]["resumed_from"] == "" and int(first[0]["chunks_run"]) >= 1
    optimizers.main(argv)  # the same command: resumes, computes nothing
    second = _summary(tmp_path)
    assert second[0]["chunks_run"] == "0" and second[0]["resumed_from"] != ""
    keys = ("setting", "frozen", "final_mean", "auc_mean")
    assert [{k: r[k] for k in keys} for r in second] == [
        {k: r[k] for k in keys} for r in first
    ]
