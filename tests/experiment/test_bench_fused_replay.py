"""The replay benchmark script (the card's one call): a CPU smoke run and its JSON."""

import json
import os
import pathlib
import subprocess
import sys

REPO = pathlib.Path(__file__).resolve().parents[2]


def test_an_interpret_mode_row_has_times_and_the_precision_check(tmp_path):
    out = tmp_path / "replay.json"
    argv = ["--interpret", "--presets", "octopus", "--learners", "1"]
    argv += ["--env-steps", "1", "--repeats", "1", "--programs", "chunked,xla"]
    argv += ["--chunked", "32x4", "--json", str(out)]
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    script = REPO / "experiments" / "bench_fused_replay.py"
    subprocess.run([sys.executable, str(script), *argv], check=True, env=env)
    result = json.loads(out.read_text())
    assert result["meta"]["interpret"] and result["meta"]["backend"] == "cpu"
    (row,) = result["rows"]
    assert row["preset"] == "octopus" and row["learners"] == 1
    assert row["chunked_32x4_s"] > 0 and row["xla_s"] > 0
    # One environment step of the chunked drop-in against XLA's, from the
    # same state: float32 round-off in interpret mode.
    assert 0 < row["chunked_32x4_max_scaled_diff"] < 1e-4
    assert row["xla_state_finite"]
