"""experiments/compare_runs.py: the before/after table of two sweeps' CSVs.

Two synthetic runs of a sweep: one setting with the same returns on both
sides, one whose returns move by many standard deviations. The table must
call the first alike (p = 1 on identical seed means) and the second different
(every p small), and a row written twice (a resumed run) counts once.
"""

import csv
import importlib.util
import pathlib

import numpy as np
import pytest

SCRIPT = pathlib.Path(__file__).resolve().parents[2] / "experiments" / "compare_runs.py"
FIELDS = ["chunk", "setting", "seed", "episode", "return"]


@pytest.fixture(scope="module")
def compare_runs():
    spec = importlib.util.spec_from_file_location("compare_runs_script", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _write(path, returns, duplicate_first=False):
    """``returns``: ``{setting: [seeds, episodes]}`` -> a curves CSV."""
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=FIELDS)
        writer.writeheader()
        for setting, table in returns.items():
            for seed, row in enumerate(table):
                for episode, value in enumerate(row):
                    writer.writerow(
                        dict(
                            chunk=0,
                            setting=setting,
                            seed=seed,
                            episode=episode,
                            **{"return": value},
                        )
                    )
        if duplicate_first:  # a resumed run re-logs a row: its last copy wins
            setting = next(iter(returns))
            writer.writerow(
                dict(
                    chunk=1,
                    setting=setting,
                    seed=0,
                    episode=0,
                    **{"return": returns[setting][0][0]},
                )
            )


def _p_values(row: str) -> list[float]:
    return [float(cell) for cell in row.strip("|").split("|")[4:]]


def test_alike_and_shifted_settings(compare_runs, tmp_path):
    rng = np.random.default_rng(0)
    same = rng.normal(-300.0, 50.0, size=(8, 12))
    before = {"fixed point": same, "beta=1e-2": rng.normal(-300.0, 5.0, (8, 12))}
    after = {"fixed point": same, "beta=1e-2": rng.normal(-200.0, 5.0, (8, 12))}
    _write(tmp_path / "a.csv", before, duplicate_first=True)
    _write(tmp_path / "b.csv", after)
    runs = [compare_runs.read_returns([tmp_path / n]) for n in ("a.csv", "b.csv")]
    assert len(runs[0]["fixed point"]["0:0"]) == 12  # the duplicate counted once

    first, last = compare_runs.stage(runs, None, None)
    assert (first, last) == (2, 12)
    header, rule, alike, shifted = compare_runs.compare(*runs, first, last)
    assert alike.startswith("| fixed point | 8/8 |")
    assert _p_values(alike)[0] == 1.0 and min(_p_values(alike)) > 0.5
    assert shifted.startswith("| beta=1e-2 | 8/8 |")
    assert max(_p_values(shifted)) < 0.01
