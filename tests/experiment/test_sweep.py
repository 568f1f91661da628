"""The sweep driver: CSV rows per finished episode, early stop, exact resume."""

import csv
import pathlib
import shutil
import sys

import numpy as np
import pytest

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "acer"))
from acer_toy_setup import toy_config  # noqa: E402

from acerjax.experiment.sweep import SweepSpec, run_sweep  # noqa: E402

EPISODES = 4


def _spec():
    return SweepSpec(
        name="toy",
        config=toy_config(True, comp_steps=2, max_episodes=40),
        constants=(1e-2,),
        seeds=2,
        episodes=EPISODES,
        env_steps=3000,
        chunk_steps=100,
        checkpoint_every_s=0.0,  # every chunk: a test drops the newest ones
    )


def _rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope="module")
def full_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep_full")
    return out, run_sweep(_spec(), out, progress=False, smooth=1)


def test_one_row_per_finished_episode_and_early_stop(full_run):
    out, result = full_run
    rows = _rows(out / "toy_curves.csv")
    keys = [(r["setting"], r["seed"], int(r["episode"])) for r in rows]
    assert len(keys) == len(set(keys))  # no duplicates
    expected = {
        (s, str(k), e)
        for s in ("fixed_point", "const_1e-02")
        for k in range(2)
        for e in range(EPISODES)
    }
    assert set(keys) == expected  # episodes past the target are not logged
    # The run stopped at the first chunk in which every learner had finished
    # EPISODES episodes, well before its 3000-step budget.
    counts = result.metrics["episode/count"]
    assert counts.min() >= EPISODES
    steps = int(result.metrics["train/env_steps"].max())
    assert steps < 3000 and steps % 100 == 0
    assert sorted(p.name for p in (out / "figures").iterdir()) == sorted(
        f"toy_{n}.png"
        for n in (
            "return",
            "efficiency",
            "duration",
            "duration_fp",
            "return_fp",
            "step_sizes",
        )
    )
    # Rows carry the learner's own episode data (lengths are positive ints,
    # constants log their constant step-size).
    for r in rows:
        assert int(r["length"]) >= 1
        expected = float(r["return"]) / int(r["length"])
        assert float(r["reward_per_step"]) == pytest.approx(expected, rel=1e-6)
        if r["setting"] == "const_1e-02":
            assert float(r["actor_step_size"]) == pytest.approx(1e-2)


def test_resume_after_losing_checkpoints_gives_identical_results(full_run, tmp_path):
    out_full, result_full = full_run
    out = tmp_path / "sweep"
    first = run_sweep(_spec(), out, progress=False, smooth=1)
    # An interrupted run: the newest checkpoints never made it to disk and the
    # CSV holds rows of chunks after the surviving checkpoint.
    ckpts = sorted((out / "checkpoints" / "toy").glob("chunk_*"))
    for c in ckpts[1:]:
        shutil.rmtree(c)
    again = run_sweep(_spec(), out, progress=False, smooth=1)
    assert again.resumed_from is not None and again.chunks_run >= 1
    assert _rows(out / "toy_curves.csv") == _rows(out_full / "toy_curves.csv")
    for key in ("episode/return", "episode/length", "train/env_steps"):
        np.testing.assert_array_equal(again.metrics[key], result_full.metrics[key])
        np.testing.assert_array_equal(first.metrics[key], result_full.metrics[key])


def test_the_user_is_told_where_results_went_and_what_they_say(full_run):
    from acerjax.experiment.cli import sweep_report

    out, result = full_run
    report = sweep_report(result, wall_seconds=75.0)
    assert f"curves:  {out / 'toy_curves.csv'}" in report
    assert f"summary: {out / 'toy_summary.json'}" in report
    assert f"figures: {out / 'figures'} (6 PNG files)" in report
    table = [ln for ln in report.splitlines() if ln.startswith("| const_1e-02 |")]
    assert len(table) == 4  # one verdict per stage of the 4 episodes
    # 2 seeds a setting: below the minimum, each stage says so, seeds shown.
    assert all(ln.split("|")[3].strip() == "2 / 2" for ln in table)
    assert all(ln.split("|")[7].strip() == "too few seeds to call" for ln in table)
    assert report.splitlines()[-1].startswith("wall time 75 s (")


def test_figures_say_what_run_they_show(full_run):
    from acerjax.experiment.sweep import build_batch, figure_title

    title = figure_title(_spec(), build_batch(_spec(), None), smooth=10)
    assert title.splitlines()[0] == (
        "toy: 2 settings × 2 seeds, 4 episodes, comp_steps 2, cpu"
    )
    assert "trailing mean over 10 episodes" in title.splitlines()[1]


def test_rerun_with_other_flags_is_one_line_naming_the_fields(full_run, capsys):
    import dataclasses

    from acerjax.experiment.cli import SweepScript

    out, _ = full_run
    script = SweepScript(
        name="toy",
        description="toy",
        sizes={"small": {}},
        add_flags=lambda p: None,
        build_spec=lambda args, size: dataclasses.replace(_spec(), seeds=3),
    )
    with pytest.raises(SystemExit) as info:
        script.main(["--out", str(out), "--no-progress"])
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "different configuration" in err
    assert "seeds: 2 -> 3" in err


def test_a_signal_stops_the_script_with_status_75_and_the_rerun_goes_on(
    full_run, tmp_path, monkeypatch, capsys
):
    import dataclasses
    import json
    import os
    import signal

    from acerjax.experiment import sweep
    from acerjax.experiment.cli import SweepScript
    from acerjax.experiment.runner import EXIT_STOPPED

    out_full, _ = full_run
    out = tmp_path / "sweep"
    # Saves only at a stop and at the end: the stop's checkpoint is the one
    # the rerun resumes from.
    spec = dataclasses.replace(_spec(), checkpoint_every_s=3600.0)
    script = SweepScript(
        name="toy",
        description="toy",
        sizes={"small": {}},
        add_flags=lambda p: None,
        build_spec=lambda args, size: spec,
    )
    log_chunk = sweep.log_chunk

    def signalled_while_logging_chunk_1(log, spec, batch, chunk, view):
        log_chunk(log, spec, batch, chunk, view)
        if chunk == 1:
            # Between chunks: the next one runs, is saved, and the run stops.
            os.kill(os.getpid(), signal.SIGTERM)

    monkeypatch.setattr(sweep, "log_chunk", signalled_while_logging_chunk_1)
    argv = ["--out", str(out), "--no-progress"]
    with pytest.raises(SystemExit) as info:
        script.main(argv)
    assert info.value.code == EXIT_STOPPED
    assert "run the same command again" in capsys.readouterr().out
    summary = json.loads((out / "toy_summary.json").read_text())
    assert summary["stopped_by_request"] and summary["checkpoints_saved"] == [2]
    assert not (out / "figures").exists()
    assert sorted(p.name for p in (out / "checkpoints" / "toy").iterdir()) == [
        "chunk_000002"
    ]

    monkeypatch.setattr(sweep, "log_chunk", log_chunk)
    result = script.main(argv)
    assert result.resumed_from == 2 and not result.stopped_by_request
    assert (out / "toy_curves.csv").read_bytes() == (
        out_full / "toy_curves.csv"
    ).read_bytes()
    assert len(result.figures) == 6


def test_checkpoint_every_s_is_checked_and_reaches_the_spec():
    import dataclasses

    from acerjax.experiment.cli import SweepScript

    with pytest.raises(ValueError, match="checkpoint_every_s"):
        dataclasses.replace(_spec(), checkpoint_every_s=-1.0)
    script = SweepScript(
        name="toy",
        description="toy",
        sizes={"small": {}},
        add_flags=lambda p: None,
        build_spec=lambda args, size: _spec(),
    )
    assert script.parse(["--checkpoint-every-s", "300"])[1].checkpoint_every_s == 300
    assert script.parse([])[1].checkpoint_every_s == 0.0  # the spec's own
    with pytest.raises(SystemExit) as info:
        script.parse(["--checkpoint-every-s", "-5"])
    assert info.value.code == 2
