"""Stage statistics and fixed-point-vs-constant verdicts on hand-built rows."""

import math

import numpy as np
import pytest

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


def test_verdicts_follow_the_two_standard_error_rule():
    fp = _rows("fixed_point", [[10, 10], [12, 12], [14, 14]])
    clearly_worse = _rows("const_1e-02", [[0, 0], [1, 1], [2, 2]])
    close = _rows("const_1e-03", [[11, 11], [12, 12], [13, 13]])
    clearly_better = _rows("const_1e-04", [[30, 30], [31, 31], [32, 32]])
    stats = stage_stats(fp + clearly_worse + close + clearly_better, [(0, 2)])
    verdicts = {c.constant: c.verdict for c in compare_to_constants(stats)}
    assert verdicts == {
        "const_1e-02": "better",
        "const_1e-03": "tie",
        "const_1e-04": "worse",
    }


def test_frozen_settings_are_reported_not_compared():
    fp = _rows("fixed_point", [[1, 1, 1, 1]])
    frozen = _rows("const_1e-01", [[0, 0]])  # stopped after 2 episodes
    stats = stage_stats(fp + frozen, [(0, 2), (2, 4)])
    late = [s for s in stats if s.setting == "const_1e-01" and s.start == 2][0]
    assert late.runs == 0 and math.isnan(late.return_mean)
    verdicts = [(c.start, c.verdict) for c in compare_to_constants(stats)]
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
                learners=6,
                faulted_learners=["const_1e-01", "const_1e-01", "const_1e-02"],
            )
        )
    )
    assert diverged_settings(summary) == ["const_1e-01"]  # 1e-02: one of two
    rows = (
        _rows("fixed_point", [[1, 1], [2, 2]])
        + _rows("const_1e-01", [[-5.0]])
        + _rows("const_1e-02", [[-9, -9], [-8, -8]])
    )
    stats = stage_stats(rows, [(0, 2)])
    verdicts = {c.constant: c.verdict for c in compare_to_constants(stats)}
    assert verdicts["const_1e-01"] == "better"  # what one trivial episode says
    diverged = diverged_settings(summary)
    verdicts = {
        c.constant: c.verdict for c in compare_to_constants(stats, diverged=diverged)
    }
    assert verdicts == {"const_1e-01": "diverged", "const_1e-02": "better"}
    table = markdown_tables(stats, diverged=diverged)
    assert "| const_1e-01 | 0–1 | 1 |" not in table  # no statistics row
    assert "| const_1e-01 | 0–1 | — | — | diverged |" in table
