"""Stage statistics and fixed-point-vs-constant verdicts on hand-built rows."""

import math

import numpy as np
import pytest
from scipy import stats

from acerjax.analysis.claims import compare_to_constants, equal_stages, stage_stats


def _rows(setting, returns, *, success=None, lengths=None, beta=1e-3):
    """Rows of ``returns[seed][episode]``; success/lengths likewise."""
    out = []
    for seed, run in enumerate(returns):
        for ep, ret in enumerate(run):
            out.append(
                dict(
                    setting=setting,
                    seed=str(seed),
                    episode=str(ep),
                    **{"return": str(ret)},
                    length=str(lengths[seed][ep] if lengths else 100),
                    success=str(bool(success[seed][ep]) if success else False),
                    actor_step_size=str(beta),
                    critic_step_size=str(beta / 10),
                )
            )
    return out


def test_stage_means_average_runs_then_report_standard_error():
    rows = _rows("fixed_point", [[0, 2, 10, 10], [2, 4, 20, 30]])
    first, second = stage_stats(rows, [(0, 2), (2, 4)])
    assert first.runs == 2
    assert first.return_mean == pytest.approx(2.0)  # runs: 1 and 3
    assert first.return_se == pytest.approx(np.std([1, 3], ddof=1) / math.sqrt(2))
    assert second.return_mean == pytest.approx(17.5)  # runs: 10 and 25


def test_success_length_counts_only_successful_episodes():
    rows = _rows(
        "fixed_point",
        [[0, 0, 0]],
        success=[[1, 0, 1]],
        lengths=[[80, 500, 120]],
    )
    (s,) = stage_stats(rows, [(0, 3)])
    assert s.success == pytest.approx(2 / 3)
    assert s.success_length == pytest.approx(100.0)
    assert s.length_mean == pytest.approx(700 / 3)


def test_step_sizes_are_geometric_means():
    rows = _rows("fixed_point", [[0]], beta=1e-2) + _rows(
        "fixed_point", [[0]], beta=1e-4
    )
    rows[1]["seed"] = "1"
    (s,) = stage_stats(rows, [(0, 1)])
    assert s.actor_step_size == pytest.approx(1e-3)


def _seed_means_rows(setting, means):
    """One two-episode run per seed whose stage mean is ``means[seed]``."""
    return _rows(setting, [[m - 1, m + 1] for m in means])


def _verdicts(*settings, min_seeds=None):
    rows = [r for name, means in settings for r in _seed_means_rows(name, means)]
    kwargs = {} if min_seeds is None else {"min_seeds": min_seeds}
    return {
        c.constant: c
        for c in compare_to_constants(stage_stats(rows, [(0, 2)]), **kwargs)
    }


def test_welch_matches_scipy_on_the_per_seed_means():
    # Independent reference: scipy's Welch test and interval on the raw
    # per-seed means (what stage_stats averages each run down to).
    fp, const = [10.0, 14.0, 9.0, 12.0, 15.0, 11.0], [6.0, 13.0, 2.0, 9.0, 4.0]
    c = _verdicts(("fixed_point", fp), ("const_1e-03", const))["const_1e-03"]
    ref = stats.ttest_ind(fp, const, equal_var=False)
    assert (c.runs, c.runs_constant) == (6, 5)
    assert c.t == pytest.approx(ref.statistic)
    assert c.p == pytest.approx(ref.pvalue)
    assert c.df == pytest.approx(ref.df)
    low, high = ref.confidence_interval(0.95)
    assert (c.ci_low, c.ci_high) == (pytest.approx(low), pytest.approx(high))
    assert c.advantage == pytest.approx(np.mean(fp) - np.mean(const))


def test_verdicts_at_five_seeds_follow_welchs_test():
    # Known answers: a shift of 10 against a spread of ~1.6 is significant
    # (p ≈ 8e-6), a shift of 0.2 is not (p ≈ 0.85).
    base = [10.0, 12.0, 11.0, 9.0, 13.0]
    v = _verdicts(
        ("fixed_point", base),
        ("const_1e-02", [x - 10 for x in base]),
        ("const_1e-03", [x + 0.2 for x in base[::-1]]),
        ("const_1e-04", [x + 10 for x in base]),
    )
    assert {k: c.verdict for k, c in v.items()} == {
        "const_1e-02": "better",
        "const_1e-03": "tie",
        "const_1e-04": "worse",
    }
    assert v["const_1e-02"].p < 1e-5 and v["const_1e-03"].p > 0.5


def test_two_seeds_are_too_few_to_call_even_far_apart():
    # The case a z-test on seed means gets wrong: 2 seeds a side, z = -3.9,
    # "worse" by |z| > 2; Welch's t has df ≈ 1.3 and p ≈ 0.11 (scipy).
    v = _verdicts(("fixed_point", [-440.0, -420.0]), ("const_1e-02", [-300.0, -350.0]))
    c = v["const_1e-02"]
    assert c.verdict == "too few seeds to call"
    assert c.p > 0.05 and c.t < -3  # the test is reported anyway
    assert (c.runs, c.runs_constant) == (2, 2)


def test_a_clear_difference_below_the_minimum_is_still_not_called():
    # 4 seeds with p ≈ 6e-7: significant, yet below MIN_SEEDS = 5 no verdict;
    # lowering the minimum gives one.
    fp, const = [20.0, 21.0, 22.0, 23.0], [0.0, 1.0, 2.0, 3.0]
    args = (("fixed_point", fp), ("const_1e-03", const))
    assert _verdicts(*args)["const_1e-03"].verdict == "too few seeds to call"
    assert _verdicts(*args, min_seeds=4)["const_1e-03"].verdict == "better"


def test_false_positives_stay_near_the_test_level():
    # Known answer under the null: both settings draw seed means from one
    # normal, 5 seeds each; "better" or "worse" must come ~5 % of the time
    # (400 trials: 5 % ± 3.3 % at three binomial sigmas).
    rng = np.random.default_rng(0)
    called = 0
    for _ in range(400):
        a, b = rng.normal(0, 30, (2, 5))
        verdict = _verdicts(("fixed_point", a), ("const_1e-03", b))["const_1e-03"]
        called += verdict.verdict != "tie"
    assert 0.017 < called / 400 < 0.083


def test_the_table_prints_the_seeds_next_to_each_verdict():
    from acerjax.analysis.claims import verdict_table

    rows = _seed_means_rows("fixed_point", [1.0, 2.0]) + _seed_means_rows(
        "const_1e-03", [5.0, 6.0, 7.0]
    )
    (line,) = [
        ln
        for ln in verdict_table(stage_stats(rows, [(0, 2)])).splitlines()
        if ln.startswith("| const_1e-03")
    ]
    cells = [c.strip() for c in line.split("|")[1:-1]]
    assert cells[2] == "2 / 3" and cells[-1] == "too few seeds to call"


def test_frozen_settings_are_reported_not_compared():
    fp = _rows("fixed_point", [[1, 1, 1, 1]] * 5)
    frozen = _rows("const_1e-01", [[0, 0]] * 5)  # stopped after 2 episodes
    by_stage = stage_stats(fp + frozen, [(0, 2), (2, 4)])
    late = [s for s in by_stage if s.setting == "const_1e-01" and s.start == 2][0]
    assert late.runs == 0 and math.isnan(late.return_mean)
    verdicts = [(c.start, c.verdict) for c in compare_to_constants(by_stage)]
    assert verdicts == [(0, "better"), (2, "no runs")]


def test_equal_stages_cover_all_episodes():
    assert equal_stages(240, 4) == [(0, 60), (60, 120), (120, 180), (180, 240)]
    assert equal_stages(5, 2) == [(0, 2), (2, 5)]


def test_diverged_settings_come_from_the_summary_and_are_marked(tmp_path):
    import json

    from acerjax.analysis.claims import diverged_settings, markdown_tables

    summary = tmp_path / "octopus_summary.json"
    summary.write_text(
        json.dumps(
            dict(
                settings=["fixed_point", "const_1e-01", "const_1e-02"],
                learners=15,
                faulted_learners=["const_1e-01"] * 5 + ["const_1e-02"],
            )
        )
    )
    assert diverged_settings(summary) == ["const_1e-01"]  # 1e-02: one of five
    rows = (
        _rows("fixed_point", [[1, 1], [2, 2], [1, 2], [2, 1], [1, 3]])
        + _rows("const_1e-01", [[-5.0], [-6.0], [-5.0], [-7.0], [-5.0]])
        + _rows("const_1e-02", [[-9, -9], [-8, -8], [-9, -8], [-7, -9], [-8, -9]])
    )
    by_stage = stage_stats(rows, [(0, 2)])
    verdicts = {c.constant: c.verdict for c in compare_to_constants(by_stage)}
    assert verdicts["const_1e-01"] == "better"  # what one episode a run says
    diverged = diverged_settings(summary)
    verdicts = {
        c.constant: c.verdict for c in compare_to_constants(by_stage, diverged=diverged)
    }
    assert verdicts == {"const_1e-01": "diverged", "const_1e-02": "better"}
    table = markdown_tables(by_stage, diverged=diverged)
    assert "| const_1e-01 | 0–1 | 5 |" not in table  # no statistics row
    assert "| const_1e-01 | 0–1 | 5 / 5 | — | — | — | diverged |" in table


def test_one_run_a_side_is_never_called():
    rows = _seed_means_rows("fixed_point", [5.0]) + _seed_means_rows(
        "const_1e-03", [1.0]
    )
    (c,) = compare_to_constants(stage_stats(rows, [(0, 2)]), min_seeds=1)
    assert c.verdict == "too few seeds to call" and math.isnan(c.p)
