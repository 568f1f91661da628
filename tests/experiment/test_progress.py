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


@pytest.mark.parametrize("enabled", [False, None])  # None: StringIO is not a TTY
def test_disabled_bar_writes_nothing(enabled):
    out = io.StringIO()
    bar = ChunkProgress(
        env_steps_per_chunk=10, stats_fn=_explode, enabled=enabled, file=out
    )
    bar.start(first_chunk=0, total_chunks=2)
    bar.update(_metrics(0.0))
    bar.close()
    assert out.getvalue() == ""
    assert not bar.active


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
    import pytest

    from acerjax.experiment.cli import sweep_parser

    p = sweep_parser("test", {"small": {}})
    assert p.parse_args(["--progress"]).progress
    assert p.parse_args(["--no-progress"]).no_progress
    with pytest.raises(SystemExit):  # one or the other
        p.parse_args(["--progress", "--no-progress"])
