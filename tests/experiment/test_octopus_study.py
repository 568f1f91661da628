"""The octopus study script: its paper-size plan, and a tiny run on the CPU.

The tiny run (one program: the reference and the k₀ arms, 2 seeds, 4
episodes of at most 50 steps, 2 replay steps per step) goes through the
whole script: the sweep, the completion test, a rerun that finds it
complete, and the analysis (per-question CSV, effects, tables, figure).
"""

import csv
import importlib.util
import json
import pathlib

import pytest

REPO = pathlib.Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def study():
    path = REPO / "experiments" / "octopus_study.py"
    spec = importlib.util.spec_from_file_location("octopus_study_script", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


SCALING = {  # a made-up scaling file: the plan's arithmetic, not a measurement
    "device": "made-up",
    "date": "2026-12-21",
    "rows": [
        {"learners": 1, "replay_impl": "pallas", "ms_per_env_step": 2.0},
        {"learners": 51, "replay_impl": "pallas", "ms_per_env_step": 3.0},
        {"learners": 1, "replay_impl": "xla", "ms_per_env_step": 4.0},
        {"learners": 51, "replay_impl": "xla", "ms_per_env_step": 9.0},
    ],
}


def test_the_paper_plan_is_the_issues_design(study, tmp_path, capsys):
    scaling = tmp_path / "scaling.json"
    scaling.write_text(json.dumps(SCALING))
    assert study.main(["--size", "paper", "--plan", "--scaling", str(scaling)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[-2] == "2 programs, 490 learners"
    # One program for every arm but the other replay's (settings × 30,
    # choices × 20, α₀ × 10), then the other replay, each bounded by its
    # 120 000 steps at the interpolated cost: 460 learners are past the rows,
    # 3 + (460 − 51) / 50 = 11.18 ms; 30 xla learners 4 + 29 / 10 = 6.9 ms.
    assert lines[0] == (
        "octopus_study: 460 learners, replay pallas, at most 22.4 min"
        " (11.18 ms × 120000 steps)"
    )
    heads = [line.split(",")[0] for line in lines if not line.startswith(" ")]
    assert heads[1] == "octopus_study-replay_impl-xla: 30 learners"
    xla = next(line for line in lines if line.startswith(heads[1]))
    assert xla.endswith("at most 13.8 min (6.90 ms × 120000 steps)")
    assert lines[-1] == (
        "at most 36.2 min of chunks on made-up (2026-12-21), compiles apart"
    )
    assert "  scaling=decay                 20 seeds  (scaling)" in lines
    assert "  const_1e-04                   30 seeds  (settings)" in lines
    assert "  critic.alpha0=0.8             10 seeds  (alpha0_critic)" in lines
    assert study.ms_per_step(SCALING, "pallas", 26) == 2.5  # interpolated


def test_a_grid_without_the_reference_is_refused(study, tmp_path, capsys):
    grid = tmp_path / "g.toml"
    grid.write_text('[[axis]]\nkey = "fixed_point.k0"\nvalues = [0]\n')
    with pytest.raises(SystemExit) as err:
        study.main(["--size", "tiny", "--grid", str(grid), "--plan"])
    assert err.value.code == 2
    assert "no arm named 'fixed_point'" in capsys.readouterr().err


@pytest.fixture(scope="module")
def tiny_run(study, tmp_path_factory):
    out = tmp_path_factory.mktemp("study")
    argv = ["--size", "tiny", "--questions", "k0", "--out", str(out), "--no-progress"]
    assert study.main(argv) == 0
    return out, argv


def test_a_tiny_run_logs_every_arm_and_writes_the_analysis(tiny_run):
    out, _ = tiny_run
    with (out / "octopus_study_curves.csv").open() as f:
        rows = list(csv.DictReader(f))
    keys = {(r["setting"], r["seed"], r["episode"]) for r in rows}
    settings = ("fixed_point", "k0=0", "k0=1", "k0=5")
    assert keys == {
        (s, str(k), str(e)) for s in settings for k in (0, 1) for e in range(4)
    }
    study = json.loads((out / "study.json").read_text())
    assert study["final_stage"] == [2, 4]
    assert study["programs"] == [
        {"name": "octopus_study", "learners": 8, "arms": list(settings)}
    ]
    with (out / "effects.csv").open() as f:
        effects = list(csv.DictReader(f))
    assert [(e["question"], e["setting"], e["metric"]) for e in effects] == [
        ("k0", s, m)
        for s in settings[1:]
        for m in ("success", "return", "success_length")
    ]
    assert all(e["n"] == "2" or e["metric"] == "success_length" for e in effects)
    tables = (out / "tables.md").read_text()
    assert "### k0: k₀, periods at the origin (reference: 3)" in tables
    assert "Welch's t" in tables
    with (out / "questions" / "k0_curves.csv").open() as f:
        assert {r["setting"] for r in csv.DictReader(f)} == set(settings)
    assert (out / "figures" / "k0.png").stat().st_size > 0


def test_a_rerun_of_a_complete_study_runs_nothing(study, tiny_run, capsys):
    out, argv = tiny_run
    before = (out / "octopus_study_curves.csv").read_text()
    assert study.main(argv) == 0
    assert "octopus_study: complete" in capsys.readouterr().out
    assert (out / "octopus_study_curves.csv").read_text() == before
    # Each call is recorded with its device; the tables say where they ran.
    calls = json.loads((out / "study.json").read_text())["calls"]
    assert len(calls) == 2 and calls[0]["backend"] == "cpu"
    assert "run by 2 calls on cpu (cpu), " in (out / "tables.md").read_text()


def test_a_call_past_its_deadline_starts_no_program(study, tmp_path, capsys):
    argv = ["--size", "tiny", "--out", str(tmp_path), "--deadline", "0"]
    assert study.main([*argv, "--export", str(tmp_path / "export")]) == 3
    out = capsys.readouterr().out
    assert "not finished: ['octopus_study']" in out
    assert not list(tmp_path.glob("*_curves.csv"))
    assert (tmp_path / "export" / "study.json").exists()


def test_programs_picks_what_a_call_runs(study, tmp_path, capsys, monkeypatch):
    import acerjax.experiment.sweep as sweep

    ran = []
    monkeypatch.setattr(sweep, "run_sweep", lambda spec, *a, **k: ran.append(spec))
    argv = ["--size", "tiny", "--questions", "k0", "replay", "--out", str(tmp_path)]
    other = "octopus_study-replay_impl-pallas"
    assert study.main([*argv, "--programs", other]) == 3
    assert [s.name for s in ran] == [other]
    assert f"not finished: ['octopus_study', '{other}']" in capsys.readouterr().out
    with pytest.raises(SystemExit) as err:
        study.main([*argv, "--programs", "octopus_study-k0"])
    assert err.value.code == 2
    assert "--programs: no program ['octopus_study-k0']" in capsys.readouterr().err


def test_another_design_in_the_same_folder_is_refused(study, tiny_run, capsys):
    out, argv = tiny_run
    other = [a if a != "k0" else "n_min" for a in argv]  # other arms, same program
    with pytest.raises(SystemExit) as err:
        study.main(other)
    assert err.value.code == 2
    err = capsys.readouterr().err
    assert f"error: {out} holds another study: ['programs', 'arms'] differ" in err
    assert json.loads((out / "study.json").read_text())["programs"][0]["arms"][1] == (
        "k0=0"
    )  # the record of the run in the folder is kept
