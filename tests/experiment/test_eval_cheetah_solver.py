"""experiments/eval_cheetah_solver.py: a sweep's checkpoint scored under two solvers.

A tiny half-cheetah sweep's fresh carry is saved as its checkpoint (no chunk
is compiled), then the script restores it and runs its policies under the C
engine at the model's solver and at (1, 4). The paired statistics are
checked against a hand computation.
"""

import importlib.util
import json
import pathlib

import jax
import numpy as np
import pytest

pytest.importorskip("mujoco")

REPO = pathlib.Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def script():
    path = REPO / "experiments" / "eval_cheetah_solver.py"
    spec = importlib.util.spec_from_file_location("eval_cheetah_solver", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_paired_summary_is_the_t_interval_of_the_differences(script):
    # d = [1, 2, 3]: mean 2, sd 1, se 1/sqrt(3); t(0.975, 2) = 4.302653.
    s = script.paired_summary([11.0, 12.0, 13.0], [10.0, 10.0, 10.0])
    assert s["n"] == 3 and s["difference_mean"] == pytest.approx(2.0)
    assert s["difference_se"] == pytest.approx(1 / np.sqrt(3))
    half = 4.302653 / np.sqrt(3)
    assert s["difference_ci95"] == pytest.approx([2 - half, 2 + half], rel=1e-6)
    assert script.paired_summary([1.0], [0.0])["difference_ci95"] is None


def test_a_checkpoint_is_scored_under_both_solvers(script, tmp_path):
    from acerjax.experiment.checkpoint import CheckpointStore
    from acerjax.experiment.sweep import (
        build_batch,
        checkpoint_config,
        compile_programs,
    )

    flags = [
        "--seeds", "2", "--constants", "1e-5", "--comp-steps", "1",
        "--buffer-size", "64", "--backend", "c", "--time-scale", "paper",
        "--solver-iterations", "1", "--ls-iterations", "4", "--out", str(tmp_path),
    ]  # fmt: skip
    _, spec, out = script.load_cheetah().SCRIPT.parse(flags)
    batch = build_batch(spec, None)
    init_fn, chunk_fn, _ = compile_programs(spec, batch)
    carry = init_fn()
    metrics = jax.tree.map(
        lambda s: np.zeros(s.shape, s.dtype), jax.eval_shape(chunk_fn, carry)[1]
    )
    with CheckpointStore(out / "checkpoints" / spec.name) as store:
        store.save(
            0,
            {"carry": carry, "metrics": metrics},
            config=checkpoint_config(spec, batch),
        )

    path = tmp_path / "eval.json"
    result = script.main([*flags, "--episodes", "2", "--json", str(path)])
    assert json.loads(path.read_text())["all"] == result["all"]
    engines = result["engines"]
    assert engines["reference"]["solver"] == [4, 50]  # the model's own
    assert engines["trained_with"]["solver"] == [1, 4]
    assert result["all"]["n"] == 4 and result["per_setting"]["fixed_point"]["n"] == 2
    ref = np.asarray(result["returns"]["reference"])
    got = np.asarray(result["returns"]["trained_with"])
    assert ref.shape == got.shape == (4, 2) and np.isfinite(ref).all()
    # Both engines ran the same policies from the same resets: the returns
    # differ by the physics only, and the statistics are of those returns.
    assert result["all"]["difference_mean"] == pytest.approx(
        float((ref.mean(1) - got.mean(1)).mean())
    )
    assert not np.array_equal(ref, got)
