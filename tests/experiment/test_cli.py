"""The sweep scripts' flags: bad input is one line and exit status 2; the rest honoured.

The flags are parsed in-process through the scripts' own ``SweepScript`` (no
sweep runs); one subprocess checks what a user sees end to end.
"""

import importlib.util
import os
import pathlib
import subprocess
import sys

import pytest

REPO = pathlib.Path(__file__).resolve().parents[2]


def _load(name):
    path = REPO / "experiments" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(f"{name}_script", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def octopus():
    return _load("octopus").SCRIPT


@pytest.mark.parametrize(
    ("argv", "flag", "reason"),
    [
        (["--seeds", "0"], "--seeds", "must be >= 1, got 0"),
        (["--chunk-steps", "0"], "--chunk-steps", "must be >= 1, got 0"),
        (["--episodes", "-5"], "--episodes", "must be >= 1, got -5"),
        (["--max-steps", "0"], "--max-steps", "must be >= 1, got 0"),
        (["--comp-steps", "-1"], "--comp-steps", "must be >= 0, got -1"),
        (["--constants", "abc"], "--constants", "expected a number"),
        (["--constants", "-1e-2"], "--constants", "must be a finite number > 0"),
        (["--constants", "1e-2", "inf"], "--constants", "finite number > 0"),
        (["--seeds", "two"], "--seeds", "expected an integer, got 'two'"),
    ],
)
def test_bad_flags_are_one_line_naming_the_flag(octopus, argv, flag, reason, capsys):
    with pytest.raises(SystemExit) as info:
        octopus.parse(argv)
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1, err
    assert f"argument {flag}: " in err and reason in err


def test_out_naming_a_file_is_refused(octopus, tmp_path, capsys):
    file = tmp_path / "results.txt"
    file.write_text("not a folder")
    for flag in ("--out", "--ckpt-dir"):
        with pytest.raises(SystemExit) as info:
            octopus.parse([flag, str(file)])
        assert info.value.code == 2
        err = capsys.readouterr().err
        assert f"argument {flag}: {file} is a file, not a folder" in err


def test_nothing_to_run_is_refused(octopus, capsys):
    with pytest.raises(SystemExit):
        octopus.parse(["--no-fixed-point", "--constants"])
    assert "leaves nothing to run" in capsys.readouterr().err


def test_zero_replay_and_max_steps_are_honoured(octopus):
    _, spec, out = octopus.parse(["--comp-steps", "0", "--max-steps", "700"])
    assert spec.config.comp_steps == 0  # no replay: the learner only acts
    assert spec.env_steps == 700
    assert out == pathlib.Path("runs/octopus-small")
    _, spec, _ = octopus.parse(["--episodes", "7", "--constants", "1e-2", "3e-4"])
    assert spec.env_steps == 7 * 500 and spec.episodes == 7
    assert spec.constants == (1e-2, 3e-4)
    _, spec, _ = octopus.parse(["--size", "paper", "--seeds", "3"])
    assert (spec.seeds, spec.config.comp_steps, spec.episodes) == (3, 100, 240)
    assert spec.constants == (1e-1, 1e-2, 1e-3, 1e-4)


def test_cheetah_flags_are_checked_without_building_the_env(capsys):
    cheetah = _load("cheetah").SCRIPT
    for argv, flag in (
        (["--env-steps", "0"], "--env-steps"),
        (["--buffer-size", "-3"], "--buffer-size"),
        (["--solver-iterations", "0"], "--solver-iterations"),
    ):
        with pytest.raises(SystemExit) as info:
            cheetah.parser().parse_args(argv)
        assert info.value.code == 2
        assert f"argument {flag}: must be >= 1" in capsys.readouterr().err
    assert cheetah.parser().parse_args(["--time-scale", "paper"]).time_scale == "paper"
    for argv, flag in (
        (["--time-scale", "slow"], "--time-scale"),
        (["--backend", "warp"], "--backend"),
    ):
        with pytest.raises(SystemExit) as info:
            cheetah.parser().parse_args(argv)
        assert info.value.code == 2
        assert f"argument {flag}: invalid choice" in capsys.readouterr().err


def test_cheetah_time_scale_and_backend_reach_the_env():
    module = _load("cheetah")
    p = module.SCRIPT.parser()
    args = p.parse_args(["--time-scale", "paper", "--backend", "jax"])
    config = module.build_config(args, module.SIZES["small"])
    env = config.env
    assert (env.backend, env.frame_skip, env.default_params.max_steps) == (
        "jax",
        2,
        250,
    )
    # The small size's 20 000 steps in a table with room for the paper's 3500.
    assert (config.num_env_steps, config.max_episodes) == (20_000, 3500)
    args = p.parse_args(
        ["--env-steps", "1000000", "--backend", "c", "--c-threads", "3"]
    )
    config = module.build_config(args, module.SIZES["small"])
    assert (config.env.backend, config.env.frame_skip) == ("c", 5)
    assert config.env.c_engine.threads == 3
    assert (config.num_env_steps, config.max_episodes) == (1_000_000, 1000)
    # --physics is the paper env's (the fused control step or the XLA port).
    args = p.parse_args(["--physics", "pallas"])
    with pytest.raises(ValueError, match="--physics: applies to --env paper only"):
        module.build_config(args, module.SIZES["small"])


def test_replay_impl_reaches_the_learner_config(octopus, capsys):
    _, spec, _ = octopus.parse(["--replay-impl", "pallas"])
    assert spec.config.replay_impl == "pallas"
    _, spec, _ = octopus.parse([])
    # The default: the faster one measured for the device (XLA on this CPU).
    assert spec.config.replay_impl == "auto"
    assert spec.config.effective_replay_impl == "xla"
    # The half-cheetah's 160-unit networks are not offered the fused replay
    # (XLA won on the card): a one-line refusal naming the field.
    with pytest.raises(SystemExit) as info:
        _load("cheetah").SCRIPT.parse(["--replay-impl", "pallas"])
    assert info.value.code == 2
    assert (
        "replay_impl='pallas' is offered for hidden layers" in capsys.readouterr().err
    )
    with pytest.raises(SystemExit) as info:
        octopus.parse(["--replay-impl", "triton"])
    assert info.value.code == 2
    assert "argument --replay-impl: invalid choice" in capsys.readouterr().err


def test_cheetah_paper_size_is_the_papers_sweep():
    module = _load("cheetah")
    args = module.SCRIPT.parser().parse_args(["--size", "paper"])
    spec = module.build_spec(args, module.SIZES["paper"])
    assert (spec.seeds, spec.include_fixed_point) == (10, True)
    assert spec.constants == (1e-3, 1e-4, 1e-5, 1e-6)
    assert spec.env_steps == 3500 * 250 and spec.config.max_episodes == 3500
    assert (spec.config.comp_steps, spec.config.buffer_size) == (30, 100_000)
    assert spec.config.env.frame_skip == 2


def test_a_user_sees_one_line_and_status_2():
    env = dict(os.environ, JAX_PLATFORMS="cpu", PYTHONPATH=str(REPO))
    proc = subprocess.run(
        [sys.executable, "experiments/octopus.py", "--episodes", "-5"],
        capture_output=True,
        text=True,
        cwd=REPO,
        env=env,
        timeout=120,
    )
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert proc.stderr.strip().splitlines()[-1] == (
        "octopus.py: error: argument --episodes: must be >= 1, got -5 (see --help)"
    )
