"""Metric writers: what TensorBoard and W&B get is the CSV, once per point.

A toy sweep runs with both writers (W&B offline); the event files are read
back with TensorBoard's own ``EventAccumulator``, the W&B run file with
:func:`~acerjax.experiment.wandb_writer.read_history`, and both compared with
the CSV value for value (TensorBoard stores float32). A second run is
SIGKILLed while the writers log a chunk and resumed by rerunning the command:
no point twice, none lost.
"""

import csv
import importlib.util
import os
import pathlib
import signal
import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("tensorboard")
pytest.importorskip("wandb")
from tensorboard.backend.event_processing.event_accumulator import (  # noqa: E402
    EventAccumulator,
)

from acerjax.experiment import writers as writers_module  # noqa: E402
from acerjax.experiment.tb_writer import EVENT_FILE, read_records  # noqa: E402
from acerjax.experiment.wandb_writer import read_history  # noqa: E402
from acerjax.experiment.writers import METRICS  # noqa: E402

sys.path.insert(0, str(pathlib.Path(__file__).parent))
import writer_sweep_run  # noqa: E402

REPO = pathlib.Path(__file__).resolve().parents[2]
SCRIPT = pathlib.Path(writer_sweep_run.__file__)


def _env():
    # No WANDB_* of this process: an in-process wandb.init leaves its
    # service's address there, which a child would join instead of its own.
    env = {k: v for k, v in os.environ.items() if not k.startswith("WANDB_")}
    env.update(JAX_PLATFORMS="cpu", WANDB_MODE="offline")
    env.setdefault("ACERJAX_JAX_CACHE", str(REPO / ".jax_cache"))
    return env


def _run(out, *flags):
    return subprocess.run(
        [sys.executable, str(SCRIPT), "--out", str(out), *flags],
        capture_output=True,
        text=True,
        env=_env(),
        cwd=REPO,
        timeout=600,
    )


def _csv(out):
    with open(out / "toy_curves.csv", newline="") as f:
        return list(csv.DictReader(f))


def _expected(rows):
    """``{(run, metric): [(episode, value), ...]}`` from the CSV rows."""
    want = {}
    for r in rows:
        run = f"{r['setting']}/seed{r['seed']}"
        for m in METRICS:
            value = float(r[m] == "True") if r[m] in ("True", "False") else r[m]
            want.setdefault((run, m), []).append((int(r["episode"]), float(value)))
    return want


def _tensorboard(log_dir):
    """``{(run, metric): [(step, value), ...]}`` as TensorBoard reads it."""
    got = {}
    for path in sorted(log_dir.rglob(EVENT_FILE)):
        run = path.parent.relative_to(log_dir).as_posix()
        events = EventAccumulator(str(path.parent))
        events.Reload()
        for tag in events.Tags()["scalars"]:
            points = [(e.step, e.value) for e in events.Scalars(tag)]
            got[(run, tag.split("/", 1)[1])] = points
    return got


def _wandb(out):
    """The history rows of every W&B session of the run, and their steps."""
    files = sorted((out / "wandb").glob("offline-run-*/run-*.wandb"))
    assert files, "no offline W&B run"
    rows = [row for f in files for row in read_history(f)]
    return rows, [row["_step"] for row in rows]


def _check_against_csv(out):
    rows = _csv(out)
    want = _expected(rows)
    got = _tensorboard(out / "tb")
    sweep = {k: v for k, v in got.items() if k[0] == "sweep"}
    learners = {k: v for k, v in got.items() if k[0] != "sweep"}
    assert learners.keys() == want.keys()
    for key, points in want.items():
        steps, values = zip(*points, strict=True)
        assert [s for s, _ in learners[key]] == list(steps), key  # each once
        # TensorBoard keeps float32: the CSV's value rounded to float32.
        np.testing.assert_array_equal(
            np.float32([v for _, v in learners[key]]), np.float32(values)
        )
    # The throughput of every chunk but the first computed one of a session.
    chunks = sorted({int(r["chunk"]) for r in rows})
    for tag in ("env_steps_per_second", "chunk_seconds"):
        steps = [s for s, _ in sweep[("sweep", tag)]]
        assert steps == sorted(set(steps)) and set(steps) <= set(chunks[1:])
        assert all(v > 0 for _, v in sweep[("sweep", tag)])

    history, steps = _wandb(out)
    assert len(steps) == len(set(steps))  # no point logged twice
    for (run, m), points in want.items():
        x, y = f"{run}/episode", f"{run}/{m}"
        logged = sorted((h[x], h[y]) for h in history if y in h)
        assert logged == points, (run, m)  # float64 JSON: equal to the CSV text
    return rows, sweep, history


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    out = tmp_path_factory.mktemp("writers")
    proc = _run(out)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return out


def test_tensorboard_and_wandb_hold_the_csv(uninterrupted):
    rows, sweep, history = _check_against_csv(uninterrupted)
    chunks = sorted({int(r["chunk"]) for r in rows})
    # One session: every chunk after the first (which compiles) has a
    # throughput, in TensorBoard and in W&B.
    assert [s for s, _ in sweep[("sweep", "chunk_seconds")]] == chunks[1:]
    assert [h["sweep/chunk"] for h in history if "sweep/chunk" in h] == chunks[1:]


@pytest.mark.slow
def test_killed_while_writing_then_resumed_logs_each_point_once(
    uninterrupted, tmp_path
):
    killed = _run(tmp_path, "--die-in-write", "2")
    assert killed.returncode == -signal.SIGKILL, killed.stderr[-3000:]
    # The kill left a torn record in an event file, and W&B holding chunk 2
    # (which the resume replays).
    files = list((tmp_path / "tb").rglob(EVENT_FILE))
    intact = [sum(16 + len(r) for r in read_records(p)) for p in files]
    assert any(p.stat().st_size > n for p, n in zip(files, intact, strict=True))
    history, _ = _wandb(tmp_path)
    assert 2 in [h["sweep/chunk"] for h in history if "sweep/chunk" in h]

    resumed = _run(tmp_path)
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert "resumed_from=2" in resumed.stdout
    rows, _, _ = _check_against_csv(tmp_path)
    assert rows == _csv(uninterrupted)  # the run itself is the same
    assert len(list((tmp_path / "wandb").glob("offline-run-*"))) == 2


def _script(name):
    path = REPO / "experiments" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(f"{name}_script", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.SCRIPT


def _octopus_script():
    return _script("octopus")


def test_writer_flags_reach_the_sweep(tmp_path):
    args, spec, out = _octopus_script().parse(
        [
            "--tensorboard",
            str(tmp_path / "tb"),
            "--wandb",
            "proj",
            "--out",
            str(tmp_path),
        ]
    )
    tb, wb = writers_module.make_writers(args, spec, out)
    assert tb.log_dir == tmp_path / "tb"
    assert (wb.project, wb.name, wb.out_dir) == ("proj", "octopus", tmp_path)
    args, spec, out = _octopus_script().parse([])
    assert writers_module.make_writers(args, spec, out) == []
    # The other sweep script has the same flags (the shared SweepScript).
    args = (
        _script("cheetah").parser().parse_args(["--tensorboard", "d", "--wandb", "p"])
    )
    assert (args.tensorboard, args.wandb) == ("d", "p")


@pytest.mark.parametrize(
    ("flag", "module"), [("--tensorboard", "tensorboardX"), ("--wandb", "wandb")]
)
def test_a_missing_extra_is_one_line_naming_it(flag, module, monkeypatch, capsys):
    real = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util,
        "find_spec",
        lambda name, *a: None if name == module else real(name, *a),
    )
    with pytest.raises(SystemExit) as exit_:
        _octopus_script().parse([flag, "x"])
    assert exit_.value.code == 2
    extra = flag.removeprefix("--")
    (line,) = capsys.readouterr().err.splitlines()
    assert f"{flag} needs the optional extra [{extra}]" in line
    assert f"pip install 'acerjax[{extra}]'" in line
    # The library raises the same words when the import itself fails.
    monkeypatch.setitem(sys.modules, module, None)
    with pytest.raises(ImportError, match=rf"acerjax\[{extra}\]"):
        writers_module.require(extra)


def test_the_core_install_needs_none_of_the_extras():
    # As if tensorboardX, wandb and gymnasium were not installed: the library,
    # the sweep and its CLI import; the writers and acerjax.gym name their extra.
    code = """
import sys
class NotInstalled:
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in ("tensorboardX", "tensorboard", "wandb", "gymnasium"):
            raise ModuleNotFoundError(f"No module named {name!r}", name=name)
sys.meta_path.insert(0, NotInstalled())
import acerjax
import acerjax.experiment.cli
import acerjax.experiment.sweep
from acerjax.experiment.tb_writer import TensorBoardWriter
from acerjax.experiment.wandb_writer import WandbWriter
for make, extra in (
    (lambda: TensorBoardWriter("tb"), "tensorboard"),
    (lambda: WandbWriter("p", out_dir="o", name="n"), "wandb"),
    (lambda: __import__("acerjax.gym"), "gymnasium"),
):
    try:
        make()
    except ImportError as err:
        assert f"pip install 'acerjax[{extra}]'" in str(err), err
    else:
        raise AssertionError(extra)
print("ok")
"""
    proc = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        env=dict(_env(), PYTHONPATH=str(REPO)),
        cwd=REPO,
        timeout=300,
    )
    assert proc.returncode == 0 and proc.stdout.strip() == "ok", proc.stderr[-3000:]


def _row(setting, seed, episode, value):
    return {
        "setting": setting,
        "seed": seed,
        "episode": episode,
        "return": value,
        "length": 10 + episode,
        "reward_per_step": value / (10 + episode),
        "success": episode % 2 == 1,
        "actor_step_size": 0.5,
        "critic_step_size": 0.25,
    }


def test_tensorboard_rewind_keeps_the_chunks_before(tmp_path):
    from acerjax.experiment.tb_writer import TensorBoardWriter

    tb = TensorBoardWriter(tmp_path, owner="sweep A")
    chunks = [
        [_row("fp", 0, 0, 1.0), _row("fp", 1, 0, 2.0)],
        [_row("fp", 0, 1, 3.0)],
        [_row("fp", 0, 2, 4.0), _row("fp", 1, 1, 5.0)],
    ]
    tb.rewind(0, [])
    for c, rows in enumerate(chunks):
        tb.write(c, rows, {"env_steps_per_second": 10.0 * c, "chunk_seconds": 1.0})
    with open(tmp_path / "fp" / "seed1" / EVENT_FILE, "ab") as f:
        f.write(b"\x07\x00")  # torn by a kill
    # Resume from the checkpoint of chunk 1: chunks 0 is kept, 1 and 2 replayed.
    kept = [{k: str(v) for k, v in r.items()} for r in chunks[0]]
    TensorBoardWriter(tmp_path, owner="sweep A").rewind(1, kept)
    got = _tensorboard(tmp_path)
    assert got[("fp/seed0", "return")] == [(0, 1.0)]
    assert got[("fp/seed1", "return")] == [(0, 2.0)]
    assert got[("fp/seed1", "success")] == [(0, 0.0)]
    assert got[("sweep", "env_steps_per_second")] == [(0, 0.0)]
    with pytest.raises(ValueError, match="holds the TensorBoard runs of sweep A"):
        TensorBoardWriter(tmp_path, owner="sweep B").rewind(0, [])


def test_wandb_run_file_reader_follows_records_across_blocks(tmp_path, monkeypatch):
    import wandb

    monkeypatch.setenv("WANDB_MODE", "offline")
    monkeypatch.setenv("WANDB_SILENT", "true")
    # wandb.init exports its service's address; monkeypatch restores this
    # process's environment without it once the test ends.
    monkeypatch.delenv("WANDB_SERVICE", raising=False)
    monkeypatch.setenv("WANDB_SERVICE", "")
    monkeypatch.delenv("WANDB_SERVICE")
    run = wandb.init(project="acerjax-test", dir=str(tmp_path), id="blocks01")
    # 40 kB strings: each record spans the 32 kB blocks of the file.
    for step in range(4):
        run.log({"text": f"{step}" * 40_000, "x": step / 3}, step=step)
    run.finish()
    wandb.teardown()  # stops the service this process started
    (path,) = tmp_path.glob("wandb/offline-run-*-blocks01/run-blocks01.wandb")
    assert path.stat().st_size > 3 * 32768
    history = read_history(path)
    assert [h["_step"] for h in history] == [0, 1, 2, 3]
    assert [h["x"] for h in history] == [s / 3 for s in range(4)]
    assert all(h["text"] == f"{h['_step']}" * 40_000 for h in history)
