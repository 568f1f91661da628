"""scripts/gpu_sweep.sh: the time box's exit statuses and what it tells its caller.

The sweep script is replaced by a stand-in ``python`` on ``PATH`` that
behaves as a sweep does (exits 0 when done, 75 after a graceful stop on
SIGTERM, or ignores SIGTERM until killed), so that the shell logic runs in
seconds: the time box ends, the status comes through ``timeout`` and the
last line says whether to call again.
"""

import os
import pathlib
import shutil
import subprocess

import pytest

SCRIPT = pathlib.Path(__file__).resolve().parents[1] / "scripts" / "gpu_sweep.sh"

# What the stand-in does: `python experiments/octopus.py --size paper ...`.
STAND_INS = {
    "done": "echo sweep finished; exit 0",
    # A graceful stop: the chunk in flight finished, saved, status 75.
    "graceful": "trap 'kill $!; echo stopped; exit 75' TERM; sleep 30 & wait",
    # Deaf to SIGTERM: only timeout's SIGKILL after GRACE ends it.
    "deaf": "trap '' TERM; sleep 30 & wait; sleep 30 & wait",
    "bad_flags": "echo 'octopus.py: error: argument --seeds' >&2; exit 2",
}


def _call(tmp_path: pathlib.Path, behaviour: str) -> subprocess.CompletedProcess:
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    python = bin_dir / "python"
    python.write_text(f"#!/usr/bin/env bash\n{STAND_INS[behaviour]}\n")
    python.chmod(0o755)
    run = tmp_path / "runs" / "octopus-paper"
    run.mkdir(parents=True)
    (run / "octopus_curves.csv").write_text("chunk,setting\n")
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    env.update(PATH=f"{bin_dir}:{env['PATH']}", OUT=str(tmp_path / "out"), GRACE="1")
    return subprocess.run(
        ["bash", str(SCRIPT), "octopus", "2"],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )


@pytest.mark.skipif(shutil.which("timeout") is None, reason="needs coreutils")
@pytest.mark.parametrize(
    ("behaviour", "rc", "status"),
    [
        ("done", 0, "status: done"),
        ("graceful", 75, "status: call again (rc=75"),
        ("deaf", 137, "status: call again (rc=137"),
        ("bad_flags", 2, "status: failed (rc=2)"),
    ],
)
def test_the_time_box_ends_with_the_sweeps_status(tmp_path, behaviour, rc, status):
    proc = _call(tmp_path, behaviour)
    assert proc.returncode == rc, proc.stdout + proc.stderr
    lines = proc.stdout.splitlines()
    assert lines[-1].startswith(status), proc.stdout
    assert f"rc={rc} " in proc.stdout
    # The CSV so far reaches $OUT however the call ended.
    assert (tmp_path / "out" / "octopus_curves.csv").exists()
    if behaviour == "graceful":
        assert "stopped" in proc.stdout  # the stand-in's own last words
