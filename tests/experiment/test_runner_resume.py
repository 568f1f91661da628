"""A run killed or stopped at several instants, then resumed, equals one run.

Each step runs ``toy_resumable_run.py`` in a fresh process, as a user would
rerun the same command; the ``--die-*`` flags pick where the process kills
itself (inside a save, after a commit, while logging); SIGTERM stops it
gracefully (the chunk in flight saved, exit status ``EXIT_STOPPED``), with
checkpoints on a wall-clock cadence in between.
"""

import json
import os
import pathlib
import re
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from acerjax.experiment import checkpoint as ckpt_module
from acerjax.experiment import runner

SCRIPT = pathlib.Path(__file__).with_name("toy_resumable_run.py")
REPO = pathlib.Path(__file__).resolve().parents[2]


def _run(workdir: pathlib.Path, *flags: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    env.setdefault("ACERJAX_JAX_CACHE", str(REPO / ".jax_cache"))
    return subprocess.run(
        [sys.executable, str(SCRIPT), "--workdir", str(workdir), *flags],
        capture_output=True,
        text=True,
        env=env,
        cwd=REPO,
        timeout=120,
    )


def _summary(proc: subprocess.CompletedProcess) -> dict:
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _assert_killed(proc: subprocess.CompletedProcess):
    assert proc.returncode == -signal.SIGKILL, (proc.returncode, proc.stderr[-3000:])


def _committed(workdir: pathlib.Path) -> list[str]:
    ckpt = workdir / "ckpt"
    return sorted(
        p.name for p in ckpt.iterdir() if re.fullmatch(r"chunk_\d{6}", p.name)
    )


def _staging(workdir: pathlib.Path) -> list[pathlib.Path]:
    ckpt = workdir / "ckpt"
    return [p for p in ckpt.iterdir() if ".orbax-checkpoint-tmp" in p.name]


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    workdir = tmp_path_factory.mktemp("uninterrupted")
    summary = _summary(_run(workdir))
    assert summary == {"resumed_from": None, "chunks_run": 6}
    return workdir


def test_killed_and_resumed_run_equals_uninterrupted(reference, tmp_path):
    # 1. Killed inside the save of chunk 2, after orbax wrote both items but
    #    before it renamed its temporary directory: no checkpoint 2.
    _assert_killed(_run(tmp_path, "--die-during-save", "2"))
    (staging,) = _staging(tmp_path)
    assert staging.name.startswith("chunk_000002")
    items = {p.name.split(".")[0] for p in staging.iterdir()}
    assert {ckpt_module.STATE, ckpt_module.MANIFEST} <= items
    assert _committed(tmp_path) == ["chunk_000000", "chunk_000001"]

    # 2. Resumes from chunk 1 (never from the partial 2), is killed while
    #    logging chunk 3: one of its rows written, a torn line after it.
    _assert_killed(_run(tmp_path, "--die-in-hook", "3"))
    assert _staging(tmp_path) == []
    assert _committed(tmp_path) == ["chunk_000002", "chunk_000003"]
    assert not (tmp_path / "log.csv").read_text().endswith("\n")

    # 3. Resumes from 3, killed right after committing chunk 4 (orbax has
    #    pruned chunk 2; chunk 4 is not yet logged).
    _assert_killed(_run(tmp_path, "--die-after-save", "4"))
    assert _committed(tmp_path) == ["chunk_000003", "chunk_000004"]
    assert "\n4," not in (tmp_path / "log.csv").read_text()

    # 4. Resumes from 4 and finishes.
    summary = _summary(_run(tmp_path))
    assert summary == {"resumed_from": 4, "chunks_run": 1}
    assert _committed(tmp_path) == ["chunk_000004", "chunk_000005"]

    assert (tmp_path / "log.csv").read_bytes() == (reference / "log.csv").read_bytes()
    got, want = np.load(tmp_path / "final.npz"), np.load(reference / "final.npz")
    assert sorted(got.files) == sorted(want.files)
    assert any("key" in name for name in want.files)
    for name in want.files:
        np.testing.assert_array_equal(got[name], want[name], err_msg=name)


def test_rerunning_a_finished_run_changes_nothing(reference, tmp_path):
    shutil.copytree(reference, tmp_path, dirs_exist_ok=True)
    log_before = (tmp_path / "log.csv").read_bytes()
    summary = _summary(_run(tmp_path))
    assert summary == {"resumed_from": 5, "chunks_run": 0}
    assert (tmp_path / "log.csv").read_bytes() == log_before


# --- graceful stop and the wall-clock cadence ---------------------------------

# Longer than any test run: only the last chunk, a stop and an explicit
# request save; the chunks between are logged, not saved.
RARELY = ("--checkpoint-every-s", "3600")


def _assert_stopped(proc: subprocess.CompletedProcess) -> dict:
    assert proc.returncode == runner.EXIT_STOPPED, (
        proc.returncode,
        proc.stderr[-3000:],
    )
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _chunks_logged(workdir: pathlib.Path) -> list[int]:
    lines = (workdir / "log.csv").read_text().splitlines()[1:]
    return sorted({int(line.split(",")[0]) for line in lines})


def _assert_same_as(reference: pathlib.Path, workdir: pathlib.Path):
    assert (workdir / "log.csv").read_bytes() == (reference / "log.csv").read_bytes()
    got, want = np.load(workdir / "final.npz"), np.load(reference / "final.npz")
    assert sorted(got.files) == sorted(want.files)
    for name in want.files:
        np.testing.assert_array_equal(got[name], want[name], err_msg=name)


def test_sigterm_from_outside_mid_chunk_then_the_same_command_resumes(
    reference, tmp_path
):
    # Each chunk lasts 0.5 s; SIGTERM comes once chunk 0 is logged, so it
    # lands while a later chunk is in flight. That chunk is finished, saved
    # (the only checkpoint: the cadence never came due) and logged; the
    # process exits with EXIT_STOPPED.
    flags = [*RARELY, "--chunk-sleep-s", "0.5"]
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    env.setdefault("ACERJAX_JAX_CACHE", str(REPO / ".jax_cache"))
    command = [sys.executable, str(SCRIPT), "--workdir", str(tmp_path), *flags]
    proc = subprocess.Popen(
        command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env
    )
    deadline = time.monotonic() + 120
    log = tmp_path / "log.csv"
    while not (log.exists() and "\n0," in log.read_text()):
        assert proc.poll() is None, "the run ended before it was signalled"
        assert time.monotonic() < deadline, "chunk 0 was not logged in time"
        time.sleep(0.05)
    proc.send_signal(signal.SIGTERM)
    stdout, stderr = proc.communicate(timeout=120)
    stopped = _assert_stopped(
        subprocess.CompletedProcess(command, proc.returncode, stdout, stderr)
    )
    (chunk,) = stopped["saved"]
    assert 1 <= chunk < 5 and stopped["chunks_run"] == chunk + 1
    assert _committed(tmp_path) == [f"chunk_{chunk:06d}"]
    assert _chunks_logged(tmp_path) == list(range(chunk + 1))
    assert not (tmp_path / "final.npz").exists()

    summary = _summary(_run(tmp_path, *flags))
    assert summary == {"resumed_from": chunk, "chunks_run": 5 - chunk}
    _assert_same_as(reference, tmp_path)


def test_cadence_a_kill_rewinds_to_the_last_save_and_loses_nothing(reference, tmp_path):
    # 1. SIGTERM while chunk 1 is in flight: chunk 1 is saved, exit status 75.
    stopped = _assert_stopped(_run(tmp_path, *RARELY, "--sigterm-in-chunk", "1"))
    assert stopped == {"resumed_from": None, "chunks_run": 2, "saved": [1]}
    assert _committed(tmp_path) == ["chunk_000001"]

    # 2. Resumes from 1, logs chunks 2 and 3 without saving them (the cadence
    #    is not due), is killed -9 while logging chunk 4.
    _assert_killed(_run(tmp_path, *RARELY, "--die-in-hook", "4"))
    assert _committed(tmp_path) == ["chunk_000001"]
    assert _chunks_logged(tmp_path) == [0, 1, 2, 3, 4]

    # 3. Resumes from the older checkpoint 1: the log is rewound past chunks
    #    2-4 and they are computed and logged again, once.
    summary = _summary(_run(tmp_path, *RARELY))
    assert summary == {"resumed_from": 1, "chunks_run": 4}
    assert _committed(tmp_path) == ["chunk_000001", "chunk_000005"]
    _assert_same_as(reference, tmp_path)
