"""Two JAX processes on this CPU: one sweep, sharded, checkpointed and merged.

Two subprocesses join ``jax.distributed`` on localhost (2 simulated CPU devices
each, so the global mesh has 4) and run the toy sweep of
``sharded_sweep_run.py``, interrupted after one chunk and resumed from the
checkpoint both wrote (``multiprocess_sweep_run.py``). A third subprocess runs
the same sweep as one process on 4 simulated devices: the reference, with the
same global mesh, so the two runs execute the same per-device program and must
agree bit for bit (``test_sharding.py`` relates 4 devices to 1).
"""

import csv
import json
import os
import pathlib
import shutil
import socket
import subprocess
import sys
import time

import jax
import numpy as np
import pytest

from acerjax.experiment import CheckpointError, CsvLogger, restore_checkpoint
from acerjax.experiment.csvlog import merge_logs
from acerjax.experiment.sweep import merge_process_curves

REPO = pathlib.Path(__file__).resolve().parents[2]
HERE = pathlib.Path(__file__).resolve().parent
PROCESSES = 2
TIMEOUT_S = 400


def _env(**extra):
    env = dict(os.environ)
    env.setdefault("ACERJAX_JAX_CACHE", str(REPO / ".jax_cache"))
    env.pop("XLA_FLAGS", None)  # each child sets its own device count
    return env | extra


def _free_port():
    with socket.socket() as s:
        s.bind(("localhost", 0))
        return s.getsockname()[1]


def _wait_all(procs, logs):
    """Waits for every process; one failing kills the rest (they would hang
    in a collective until the coordination service times out)."""
    deadline = time.monotonic() + TIMEOUT_S
    while any(p.poll() is None for p in procs):
        failed = any(p.returncode not in (None, 0) for p in procs)
        if failed or time.monotonic() > deadline:
            for p in procs:
                if p.poll() is None:
                    p.kill()
            break
        time.sleep(0.2)
    failures = [
        f"--- {log.name}: exit {p.wait()}\n{log.read_text()[-3000:]}"
        for p, log in zip(procs, logs, strict=True)
        if p.wait() != 0
    ]
    assert not failures, "\n".join(failures)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    one = tmp_path_factory.mktemp("one_process")
    two = tmp_path_factory.mktemp("two_processes")
    logs = [one / "stdout.log"] + [two / f"stdout.p{k}.log" for k in range(2)]
    address = f"localhost:{_free_port()}"
    commands = [
        ([str(HERE / "sharded_sweep_run.py"), "--devices", "4", "--out", str(one)], {})
    ] + [
        (
            [str(HERE / "multiprocess_sweep_run.py"), "--local-devices", "2"]
            + ["--out", str(two)],
            {
                "JAX_COORDINATOR_ADDRESS": address,
                "JAX_NUM_PROCESSES": str(PROCESSES),
                "JAX_PROCESS_ID": str(k),
            },
        )
        for k in range(PROCESSES)
    ]
    # All three at once: the reference run overlaps the two-process one.
    procs = []
    for (args, extra), log in zip(commands, logs, strict=True):
        with open(log, "w") as f:
            procs.append(
                subprocess.Popen(
                    [sys.executable, *args],
                    stdout=f,
                    stderr=subprocess.STDOUT,
                    cwd=REPO,
                    env=_env(**extra),
                )
            )
    _wait_all(procs, logs)

    def last_json(log):
        lines = [ln for ln in log.read_text().splitlines() if ln.startswith("{")]
        return json.loads(lines[-1])

    finals = [dict(np.load(two / f"final.p{k}.npz")) for k in range(PROCESSES)]
    return {
        "one": {
            "dir": one,
            "rows": list(csv.DictReader((one / "toy_curves.csv").open())),
            "metrics": dict(np.load(one / "final.npz")),
            "summary": json.loads((one / "toy_summary.json").read_text()),
        },
        "two": {
            "dir": two,
            "lines": [last_json(log) for log in logs[1:]],
            "rows": list(csv.DictReader((two / "toy_curves.csv").open())),
            "finals": finals,
            "summary": json.loads((two / "toy_summary.json").read_text()),
        },
    }


def test_each_process_runs_its_learners_and_resumes(runs):
    lines = runs["two"]["lines"]
    for k, line in enumerate(lines):
        assert line["process"] == k
        assert (line["processes"], line["devices"], line["local_devices"]) == (2, 4, 2)
        # One chunk, then resumed from its checkpoint: chunks 1 and 2 (the
        # stop condition, every learner has 5 episodes, holds after chunk 2).
        assert line["first_chunks_run"] == 1
        assert (line["resumed_from"], line["chunks_run"]) == (0, 2)
        # Every leaf of the carry and metrics was written by both processes
        # (each its own rows, and their checksums).
        assert line["checkpoint_processes"] == 2
        assert line["global_leaves"] == line["leaves"] > 0
    # 6 learners pad to 8 on 4 devices: process 0 holds rows 0-3, process 1
    # rows 4-7, of which 6 and 7 are padding and dropped.
    assert [line["learners"] for line in lines] == [[0, 1, 2, 3], [4, 5]]
    # Process 0 alone plots: the figures the one-process run made.
    figures = sorted(p.name for p in (runs["one"]["dir"] / "figures").iterdir())
    assert figures and [line["figures"] for line in lines] == [len(figures), 0]
    assert sorted(p.name for p in (runs["two"]["dir"] / "figures").iterdir()) == figures
    summary = runs["two"]["summary"]
    assert summary["process_count"] == 2 and summary["device_count"] == 4
    assert summary["padded_learners"] == 2 and summary["learners"] == 6
    assert summary["env_steps_per_learner"] == 600


def test_each_process_logs_only_its_own_learners(runs):
    two = runs["two"]["dir"]
    for k, learners in enumerate(([0, 1, 2, 3], [4, 5])):
        rows = list(csv.DictReader((two / f"toy_curves.p{k}.csv").open()))
        assert sorted({int(r["learner"]) for r in rows}) == learners
        assert len(rows) == 5 * len(learners)  # 5 episodes each, no more


def test_checkpoints_hold_every_process_shards_and_no_leftovers(runs):
    ckpt = runs["two"]["dir"] / "checkpoints" / "toy"
    assert sorted(p.name for p in ckpt.iterdir()) == ["chunk_000001", "chunk_000002"]
    last = ckpt / "chunk_000002"
    items = {p.name for p in last.iterdir() if p.is_dir()}
    assert items == {"manifest", "state"}
    names = {p.name for p in (last / "state").iterdir()}
    assert {"ocdbt.process_0", "ocdbt.process_1"} <= names


def test_merged_metrics_equal_the_one_process_run_bit_for_bit(runs):
    one, two = runs["one"], runs["two"]
    # Every cell of every row, step-sizes included: unlike 1 vs 4 devices
    # (test_sharding.py, last-bit differences in the step-size means), both
    # runs give each device 2 learners, so XLA runs the same program on each.
    assert len(one["rows"]) == 30
    assert two["rows"] == one["rows"]
    # The final metrics, reassembled from each process's own learners.
    learners = np.concatenate([f.pop("learners") for f in two["finals"]])
    assert learners.tolist() == list(range(6))
    assert set(one["metrics"]) == set(two["finals"][0])
    for name, value in one["metrics"].items():
        merged = np.concatenate([f[name] for f in two["finals"]])
        np.testing.assert_array_equal(value, merged, err_msg=name)
    for field in ("settings", "learners", "episodes_min", "faulted_learners"):
        assert one["summary"][field] == two["summary"][field]
    assert one["summary"]["padded_learners"] == two["summary"]["padded_learners"]


def test_merging_the_process_logs_again_gives_the_same_bytes(runs, tmp_path):
    two = runs["two"]["dir"]
    for k in range(PROCESSES):
        shutil.copy(two / f"toy_curves.p{k}.csv", tmp_path)
    merged = merge_process_curves(tmp_path, "toy", processes=PROCESSES)
    assert merged.read_bytes() == (two / "toy_curves.csv").read_bytes()
    with pytest.raises(ValueError, match="expected 3 per-process logs"):
        merge_process_curves(tmp_path, "toy", processes=3)


def test_a_corrupt_row_is_refused_by_every_process(runs):
    # Row 5 of the generic checkpoint's array was flipped; only process 1
    # (rows 4-7) reads and checks it, and tells process 0.
    p0, p1 = (line["corrupt_refused"] for line in runs["two"]["lines"])
    assert "['x'] does not match its sha256 checksum" in p1 and "row 5" in p1
    assert p0.endswith("process(es) [1] failed (see their log)")


def test_a_multiprocess_checkpoint_restores_in_one_process(runs, tmp_path):
    two = runs["two"]["dir"]
    expected = np.load(two / "generic_expected.npz")
    like = {
        "key": jax.eval_shape(lambda: jax.random.split(jax.random.key(0), 8)),
        "step": jax.ShapeDtypeStruct((), np.int32),
        "table": jax.ShapeDtypeStruct((8, 2), np.int32),
        "x": jax.ShapeDtypeStruct((8, 512), np.uint32),
    }
    back = restore_checkpoint(two / "generic", like, config={"toy": 1})
    np.testing.assert_array_equal(back["x"], expected["x"])
    np.testing.assert_array_equal(jax.random.key_data(back["key"]), expected["key"])
    assert int(back["step"]) == 11
    np.testing.assert_array_equal(back["table"], np.arange(16).reshape(8, 2))
    # One process checks every row: the flipped row is found here too.
    with pytest.raises(CheckpointError, match=r"sha256 .*in row 5"):
        restore_checkpoint(two / "corrupt", like, config={"toy": 1})


def test_merge_logs_refuses_different_headers(tmp_path):
    CsvLogger(tmp_path / "a.csv", ["learner", "x"]).append(0, [{"learner": 1, "x": 2}])
    CsvLogger(tmp_path / "b.csv", ["learner", "y"]).append(0, [{"learner": 0, "y": 1}])
    with pytest.raises(ValueError, match="has columns"):
        merge_logs(
            [tmp_path / "a.csv", tmp_path / "b.csv"],
            tmp_path / "m.csv",
            sort_by=["learner"],
        )


def test_a_peer_later_than_gloo_allows_still_meets_the_others(tmp_path):
    # Gloo gives a late peer 30 s at a collective; a process that compiles or
    # writes a checkpoint on a loaded machine can be later than that.
    # sharding.align_processes waits on the coordination service first.
    address = f"localhost:{_free_port()}"
    logs = [tmp_path / f"late.p{k}.log" for k in range(PROCESSES)]
    procs = []
    for k, log in enumerate(logs):
        with open(log, "w") as f:
            procs.append(
                subprocess.Popen(
                    [sys.executable, str(HERE / "late_peer_run.py"), "--late", "35"],
                    stdout=f,
                    stderr=subprocess.STDOUT,
                    cwd=REPO,
                    env=_env(
                        JAX_COORDINATOR_ADDRESS=address,
                        JAX_NUM_PROCESSES=str(PROCESSES),
                        JAX_PROCESS_ID=str(k),
                    ),
                )
            )
    _wait_all(procs, logs)
    for k, log in enumerate(logs):
        line = [ln for ln in log.read_text().splitlines() if ln.startswith("{")][-1]
        assert json.loads(line) == {"process": k, "gathered": [0, 1, 2, 3]}
