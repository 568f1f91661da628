"""The chunk progress bar: env-step counts, rate, postfix, and staying quiet."""

import io

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from acerjax.experiment import ChunkProgress, run_chunks


def _metrics(ret: float) -> dict:
    return {"train/return": np.array([ret, ret + 1.0])}


def _stats(metrics) -> dict:
    return {"return": metrics["train/return"].mean()}


def test_bar_counts_env_steps_and_shows_the_return():
    out = io.StringIO()
    bar = ChunkProgress(
        env_steps_per_chunk=500, stats_fn=_stats, enabled=True, file=out
    )
    bar.start(first_chunk=0, total_chunks=4)
    for ret in (1.0, 2.0, 3.0):
        bar.update(_metrics(ret))
    text = out.getvalue()
    bar.close()
    assert "1.50k/2.00k" in text  # 3 chunks x 500 steps of 4 x 500
    assert "step/s" in text
    assert "return=3.5" in text  # mean of [3.0, 4.0]


def test_resumed_bar_starts_where_the_run_resumes():
    out = io.StringIO()
    bar = ChunkProgress(env_steps_per_chunk=100, enabled=True, file=out)
    bar.start(first_chunk=3, total_chunks=5)
    bar.close()
    assert "300/500" in out.getvalue()  # 3 of 5 chunks of 100 steps


def _explode(metrics):
    raise AssertionError("stats_fn must not run when the bar is disabled")


def test_disabled_progress_writes_nothing():
    out = io.StringIO()
    bar = ChunkProgress(
        env_steps_per_chunk=10, stats_fn=_explode, enabled=False, file=out
    )
    bar.start(first_chunk=0, total_chunks=2)
    bar.update(_metrics(0.0))
    bar.close()
    assert out.getvalue() == ""
    assert not bar.active


def test_a_log_that_is_no_terminal_gets_a_line_per_chunk():
    out = io.StringIO()  # not a TTY
    progress = ChunkProgress(
        env_steps_per_chunk=10,
        stats_fn=_stats,
        fraction_fn=lambda m: float(m["train/return"][0]) / 4,
        totals={"return": 9},
        desc="octopus",
        file=out,
    )
    progress.start(first_chunk=1, total_chunks=8)
    for ret in (1.0, 2.0, 4.0):
        progress.update(_metrics(ret))
    progress.close()
    lines = out.getvalue().splitlines()
    assert len(lines) == 3  # no bar drawn, one line per chunk
    assert lines[0].startswith("octopus: chunk 2/8, return 1.5/9, elapsed 0:0")
    assert "ETA " in lines[0] and "ETA ?" not in lines[0]
    assert lines[1].startswith("octopus: chunk 3/8, return 2.5/9,")
    # fraction_fn says the run is done (it may stop before its last chunk).
    assert lines[2].startswith("octopus: chunk 4/8,") and lines[2].endswith("ETA done")


def test_update_before_start_and_bad_steps_are_refused():
    with pytest.raises(RuntimeError, match="before start"):
        ChunkProgress(env_steps_per_chunk=1).update({})
    with pytest.raises(ValueError, match="env_steps_per_chunk"):
        ChunkProgress(env_steps_per_chunk=0)


def test_runner_drives_the_bar(tmp_path):
    @jax.jit
    def chunk_fn(carry):
        return carry + 1, {"train/return": carry.astype(jnp.float32)[None]}

    out = io.StringIO()
    bar = ChunkProgress(env_steps_per_chunk=8, stats_fn=_stats, enabled=True, file=out)
    run_chunks(
        chunk_fn,
        lambda: jnp.zeros((), jnp.int32),
        total_chunks=3,
        ckpt_dir=tmp_path,
        config="bar",
        progress=bar,
    )
    text = out.getvalue()
    assert "24.0/24.0" in text and "return=2" in text  # tqdm unit_scale: 24.0


def test_sweep_flags_force_the_bar_on_or_off():
    from acerjax.experiment.cli import SweepScript

    script = SweepScript("t", "test", {"small": {}}, lambda p: None, lambda a, s: None)
    p = script.parser()
    assert p.parse_args(["--progress"]).progress
    assert p.parse_args(["--no-progress"]).no_progress
    with pytest.raises(SystemExit):  # one or the other
        p.parse_args(["--progress", "--no-progress"])
