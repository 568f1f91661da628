"""Effects against a reference: per-run numbers, Welch intervals, verdicts.

Expected values are computed by hand (or with scipy's formula written out)
in the comments.
"""

import math

import numpy as np
import pytest

from acerjax.analysis import effects as fx


def _rows(setting, seed, episodes):
    """CSV-like rows: ``episodes`` is ``[(return, length, success), ...]``."""
    return [
        {
            "setting": setting,
            "seed": str(seed),
            "episode": str(e),
            "return": str(r),
            "length": str(n),
            "success": str(s),
        }
        for e, (r, n, s) in enumerate(episodes)
    ]


def test_per_run_averages_each_seed_over_the_stage():
    rows = _rows("a", 0, [(9.0, 500, False), (1.0, 100, True), (3.0, 300, True)])
    rows += _rows("a", 1, [(0.0, 500, False), (2.0, 500, False), (4.0, 500, False)])
    rows += _rows("a", 1, [(0.0, 500, False), (6.0, 500, False)])  # re-logged
    runs = fx.per_run(rows, 1, 3)  # episodes 1 and 2
    np.testing.assert_allclose(runs["a"]["return"], [2.0, 5.0])  # (1+3)/2, (6+4)/2
    np.testing.assert_allclose(runs["a"]["success"], [1.0, 0.0])
    assert runs["a"]["success_length"][0] == 200.0  # (100 + 300) / 2
    assert math.isnan(runs["a"]["success_length"][1])  # never succeeded


def test_welch_interval_and_verdicts():
    # a = [1, 2, 3], b = [4, 5, 6, 7]: diff = 2 − 5.5 = −3.5; Welch:
    # se² = 1/3 + (5/3)/4 = 0.75, df = 0.75² / ((1/3)²/2 + (5/12)²/3) = 4.74...
    e = fx.effect("a", np.array([1.0, 2, 3]), "b", np.array([4.0, 5, 6, 7]), "return")
    assert e.diff == -3.5 and (e.n, e.n_reference) == (3, 4)
    se = math.sqrt(0.75)
    df = 0.75**2 / ((1 / 3) ** 2 / 2 + (5 / 12) ** 2 / 3)
    from scipy import stats

    half = stats.t.ppf(0.975, df) * se
    assert (e.low, e.high) == pytest.approx((-3.5 - half, -3.5 + half))
    assert e.verdict == "lower"
    same = fx.effect("a", np.array([1.0, 2, 3]), "b", np.array([1.5, 2.5]), "return")
    assert same.verdict == "no difference detected at 3/2 seeds"
    # NaN runs are dropped; one run left is too few.
    few = fx.effect("a", np.array([1.0, np.nan]), "b", np.array([1.0, 2]), "return")
    assert few.n == 1 and few.verdict == "too few runs"
    none = fx.effect("a", np.array([np.nan]), "b", np.array([1.0, 2]), "return")
    assert none.verdict == "no run has a value in the stage"
    # No spread on either side: the difference is exact.
    flat = fx.effect("a", np.ones(3), "b", np.zeros(3), "success")
    assert (flat.low, flat.high, flat.verdict) == (1.0, 1.0, "higher")
    tie = fx.effect("a", np.ones(3), "b", np.ones(4), "success")
    assert tie.verdict == "no difference detected at 3/4 seeds"


def test_distribution_test_and_table():
    a, b = np.arange(10.0), np.arange(10.0) + 100
    e = fx.effect("x", a, "ref", b, "return", distribution=True)
    assert e.ks_p < 1e-4  # disjoint samples of 10: KS p = 2/C(20,10) ≈ 1.1e-5
    runs = {
        "ref": {m: b / 100 for m in fx.METRICS},
        "x": {m: a / 100 for m in fx.METRICS},
    }
    found = fx.effects(runs, "ref", ["x", "missing"], distribution=True)
    assert [f.metric for f in found] == list(fx.METRICS) * 2
    # A setting without runs in the stage (all diverged) is named, n = 0.
    missing = found[len(fx.METRICS) :]
    assert {(f.setting, f.n, f.verdict) for f in missing} == {
        ("missing", 0, "no run has a value in the stage")
    }
    table = fx.markdown_table(found, digits={"success": 3})
    lines = table.splitlines()
    assert lines[0].endswith("| Welch p | KS p | conclusion |")
    assert len(lines) == 2 + 2 * len(fx.METRICS)
    assert "| x | success ratio | 10/10 | 0.045 | 1.045 | -1.000 [" in lines[2]
    rows = fx.effects_csv_rows("q", found)
    assert rows[0]["question"] == "q" and rows[0]["verdict"] == "lower"
