"""Learning-curve aggregation against hand-computed values."""

import csv

import numpy as np
import pytest

from acerjax.analysis import (
    CURVE_COLUMNS,
    geometric_mean,
    learning_curves,
    plot_sweep,
    read_curves_csv,
)
from acerjax.analysis.curves import reward_per_step


def _rows():
    # Two seeds of "fixed_point" (seed 1 has one episode fewer) and one constant.
    rows = []
    data = {
        ("fixed_point", 0): [(-10.0, 500, 0, 0.5, 0.1), (2.0, 100, 1, 0.25, 0.01)],
        ("fixed_point", 1): [(-20.0, 400, 0, 0.125, 0.001)],
        ("const_1e-02", 0): [(-30.0, 500, 0, 1e-2, 1e-2)],
    }
    # Forward speed (m/s) of each episode; an octopus-like row leaves it empty.
    speeds = {("fixed_point", 0): [0.5, 1.5], ("fixed_point", 1): [2.5]}
    for (setting, seed), eps in data.items():
        for e, (ret, length, success, a, c) in enumerate(eps):
            speed = speeds.get((setting, seed), [""] * len(eps))[e]
            rows.append(
                dict(
                    zip(
                        CURVE_COLUMNS,
                        (
                            setting,
                            seed,
                            e,
                            ret,
                            length,
                            ret / length,
                            speed,
                            bool(success),
                            a,
                            c,
                        ),
                        strict=True,
                    )
                )
            )
    return rows


def test_geometric_mean_matches_eq21_and_ignores_bad_values():
    # exp(mean(ln [1e-2, 1e-4])) = 1e-3 exactly in exact arithmetic.
    assert geometric_mean(np.array([1e-2, 1e-4])) == pytest.approx(1e-3)
    assert geometric_mean(np.array([1e-2, np.nan, 0.0, 1e-4])) == pytest.approx(1e-3)


def test_curves_average_over_seeds_and_truncate_to_complete_episodes():
    curves = learning_curves(_rows())
    fp = curves["fixed_point"]
    assert fp.seeds == 2 and fp.episode.tolist() == [0]  # seed 1 lacks episode 1
    assert fp.return_mean[0] == pytest.approx(-15.0)
    assert fp.return_std[0] == pytest.approx(5.0)
    assert fp.length_mean[0] == pytest.approx(450.0)
    assert fp.actor_step_size[0] == pytest.approx(np.sqrt(0.5 * 0.125))
    assert fp.success[0] == 0.0
    # -10/500 and -20/400: mean -0.035, std 0.015.
    assert fp.reward_per_step_mean[0] == pytest.approx(-0.035)
    assert fp.reward_per_step_std[0] == pytest.approx(0.015)
    assert curves["const_1e-02"].return_mean.tolist() == [-30.0]
    # Forward speed: 0.5 and 2.5 m/s, mean 1.5, std 1.0; none for the constant.
    assert fp.forward_speed_mean[0] == pytest.approx(1.5)
    assert fp.forward_speed_std[0] == pytest.approx(1.0)
    assert np.isnan(curves["const_1e-02"].forward_speed_mean[0])


def test_reward_per_step_is_return_over_length():
    assert reward_per_step(-30.0, 500) == pytest.approx(-0.06)
    assert reward_per_step(5.0, 0) == 0.0


def test_a_csv_without_the_derived_and_optional_columns_still_loads(tmp_path):
    old = [c for c in CURVE_COLUMNS if c not in ("reward_per_step", "forward_speed")]
    path = tmp_path / "old.csv"
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=old, extrasaction="ignore")
        w.writeheader()
        w.writerows(_rows())
    assert "reward_per_step" not in read_curves_csv(path)[0]
    fp = learning_curves(read_curves_csv(path), smooth=1)["fixed_point"]
    assert fp.reward_per_step_mean[0] == pytest.approx(-0.035)
    assert np.isnan(fp.forward_speed_mean[0])


def test_smoothing_is_a_trailing_mean():
    rows = [r for r in _rows() if r["seed"] == 0 and r["setting"] == "fixed_point"]
    c = learning_curves(rows, smooth=2)["fixed_point"]
    assert c.return_mean.tolist() == pytest.approx([-10.0, -4.0])
    assert c.success.tolist() == pytest.approx([0.0, 0.5])
    assert c.actor_step_size[1] == pytest.approx(np.sqrt(0.5 * 0.25))


def test_csv_round_trip_and_figures(tmp_path):
    path = tmp_path / "curves.csv"
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=CURVE_COLUMNS)
        w.writeheader()
        w.writerows(_rows())
    curves = learning_curves(read_curves_csv(path))
    assert curves["fixed_point"].return_mean[0] == pytest.approx(-15.0)
    paths = plot_sweep(curves, tmp_path / "fig", prefix="octopus")
    assert len(paths) == 6
    for p in paths:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and p.stat().st_size > 5000
    cheetah = plot_sweep(
        curves,
        tmp_path / "fig",
        prefix="cheetah",
        with_success=False,
        with_reward_per_step=True,
    )
    assert sorted(p.name for p in cheetah) == sorted(
        f"cheetah_{n}.png"
        for n in (
            "return",
            "duration",
            "reward_per_step",
            "duration_fp",
            "return_fp",
            "reward_per_step_fp",
            "step_sizes",
        )
    )


def test_diverged_settings_get_a_legend_entry_and_no_curve(tmp_path, monkeypatch):
    import acerjax.analysis.figures as figures

    saved = {}
    real_save = figures._save

    def capture(fig, out_dir, name, title):
        saved[name] = fig
        return real_save(fig, out_dir, name, title)

    monkeypatch.setattr(figures, "_save", capture)
    curves = learning_curves(_rows())
    plot_sweep(
        curves,
        tmp_path / "fig",
        prefix="octopus",
        diverged=["const_1e-02"],
        title="octopus: a run\nno smoothing",
    )
    ax = saved["octopus_return"].axes[0]
    assert ax.get_title() == "octopus: a run\nno smoothing"
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert labels == ["fixed point", "β = 1e-02 (all runs diverged)"]
    drawn = [line for line in ax.get_lines() if len(line.get_xdata())]
    assert len(drawn) == 1  # only the fixed point has a curve


def test_all_faulted_lists_settings_whose_every_learner_froze():
    from acerjax.experiment.sweep import all_faulted

    names = ["fixed_point", "fixed_point", "const_1e-01", "const_1e-01"]
    assert all_faulted(names, np.array([True, False, True, True])) == ["const_1e-01"]
    assert all_faulted(names, np.zeros(4, bool)) == []
