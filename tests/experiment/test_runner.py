"""run_chunks in-process: exact resume, cadence, stop requests, refusals."""

import shutil
import signal

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from acerjax.experiment import CheckpointError, run_chunks
from acerjax.experiment import checkpoint as ckpt_module
from acerjax.experiment.runner import StopOnSignal

CONFIG = {"toy": "counter", "lr": 0.5}


def init_fn():
    # A weak-typed scalar on purpose: a fresh run must not compile a different
    # program than a resumed one, whose restored carry is strongly typed.
    return {"key": jax.random.key(0), "x": jnp.zeros(3), "t": jnp.asarray(0.0)}


@jax.jit
def chunk_fn(carry):
    key, sub = jax.random.split(carry["key"])
    x = carry["x"] * 0.5 + jax.random.normal(sub, carry["x"].shape)
    t = carry["t"] + 1
    return {"key": key, "x": x, "t": t}, {"train/x_mean": x.mean(), "train/t": t}


def _bits(tree):
    tree = jax.tree.map(
        lambda v: (
            jax.random.key_data(v)
            if jax.dtypes.issubdtype(v.dtype, jax.dtypes.prng_key)
            else v
        ),
        tree,
    )
    return [(str(v.dtype), np.asarray(v).tobytes()) for v in jax.tree.leaves(tree)]


class Recorder:
    def __init__(self):
        self.events = []

    def on_chunk(self, chunk, carry, metrics):
        self.events.append(("chunk", chunk, float(metrics["train/x_mean"])))

    def on_rewind(self, next_chunk):
        self.events.append(("rewind", next_chunk))


def _run(ckpt_dir, total, rec=None, **kw):
    rec = rec or Recorder()
    result = run_chunks(
        chunk_fn,
        init_fn,
        total_chunks=total,
        ckpt_dir=ckpt_dir,
        config=kw.pop("config", CONFIG),
        on_chunk=rec.on_chunk,
        on_rewind=rec.on_rewind,
        **kw,
    )
    return result, rec


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    return _run(tmp_path_factory.mktemp("ref"), 5)


def test_fresh_run(reference):
    result, rec = reference
    assert (result.resumed_from, result.chunks_run) == (None, 5)
    assert [e[:2] for e in rec.events] == [("rewind", 0)] + [
        ("chunk", c) for c in range(5)
    ]
    assert float(result.carry["t"]) == 5.0
    assert not result.carry["t"].weak_type


def test_resumed_run_equals_uninterrupted(reference, tmp_path):
    ref, ref_rec = reference
    first, _ = _run(tmp_path, 2)
    rec = Recorder()
    second, _ = _run(tmp_path, 5, rec)
    assert (second.resumed_from, second.chunks_run) == (1, 3)
    assert _bits(second.carry) == _bits(ref.carry)
    assert _bits(second.metrics) == _bits(ref.metrics)
    # Logs are rewound to chunk 1, chunk 1 is replayed from its checkpoint:
    # the chunks 1..4 are logged with the uninterrupted run's values.
    assert rec.events[0] == ("rewind", 1)
    assert rec.events[1:] == ref_rec.events[2:]


def test_finished_run_returns_at_once(reference, tmp_path):
    _run(tmp_path, 3)
    again, rec = _run(tmp_path, 3)
    assert (again.resumed_from, again.chunks_run) == (2, 0)
    assert [e[:2] for e in rec.events] == [("rewind", 2), ("chunk", 2)]
    with pytest.raises(ValueError, match="total_chunks=2"):
        _run(tmp_path, 2)


def test_keep_bounds_the_checkpoints(tmp_path):
    _run(tmp_path, 4, keep=1)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["chunk_000003"]


def test_other_config_is_refused(tmp_path):
    _run(tmp_path, 2)
    with pytest.raises(CheckpointError, match="lr: 0.5 -> 0.25"):
        _run(tmp_path, 4, config={"toy": "counter", "lr": 0.25})


def test_corrupt_latest_checkpoint_is_refused(tmp_path):
    _run(tmp_path, 2)
    shutil.rmtree(tmp_path / "chunk_000001" / ckpt_module.MANIFEST)
    with pytest.raises(CheckpointError, match="partial checkpoint .*chunk_000001"):
        _run(tmp_path, 4)


def test_changed_carry_structure_is_refused(tmp_path):
    _run(tmp_path, 1)
    with pytest.raises(CheckpointError, match="expected pytree"):
        run_chunks(
            chunk_fn,
            lambda: dict(init_fn(), x=jnp.zeros(4)),
            total_chunks=2,
            ckpt_dir=tmp_path,
            config=CONFIG,
        )


@pytest.mark.parametrize("field,value", [("total_chunks", 0), ("keep", 0)])
def test_bad_arguments_name_the_field(tmp_path, field, value):
    kwargs = {"total_chunks": 2, "keep": 2, field: value}
    with pytest.raises(ValueError, match=field):
        run_chunks(chunk_fn, init_fn, ckpt_dir=tmp_path, config=CONFIG, **kwargs)


def test_stop_when_ends_early_and_a_resumed_run_stops_at_the_same_chunk(tmp_path):
    def stop(metrics):
        return float(metrics["train/t"]) >= 3

    first = run_chunks(
        chunk_fn,
        init_fn,
        total_chunks=10,
        ckpt_dir=tmp_path,
        config=CONFIG,
        stop_when=stop,
    )
    assert first.chunks_run == 3 and float(first.carry["t"]) == 3
    again = run_chunks(
        chunk_fn,
        init_fn,
        total_chunks=10,
        ckpt_dir=tmp_path,
        config=CONFIG,
        stop_when=stop,
    )
    assert again.resumed_from == 2 and again.chunks_run == 0
    assert _bits(again.carry) == _bits(first.carry)


# --- wall-clock cadence and stop requests -------------------------------------


class FakeClock:
    """Seconds that advance only when a chunk runs (``step`` per chunk)."""

    def __init__(self, step):
        self.now, self.step = 0.0, step

    def __call__(self):
        return self.now

    def chunk_fn(self, carry):
        self.now += self.step
        return chunk_fn(carry)


def test_cadence_saves_when_due_and_at_the_end(reference, tmp_path):
    ref, ref_rec = reference
    clock = FakeClock(10.0)
    rec = Recorder()
    result = run_chunks(
        clock.chunk_fn,
        init_fn,
        total_chunks=5,
        ckpt_dir=tmp_path,
        config=CONFIG,
        keep=5,
        on_chunk=rec.on_chunk,
        on_rewind=rec.on_rewind,
        checkpoint_every_s=25.0,
        clock=clock,
    )
    # Chunks end at t = 10, 20, 30, 40, 50: 30 s is the first >= 25 s after
    # the start, then the last chunk; chunks 0, 1 and 3 are only logged.
    assert result.saved == (2, 4)
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "chunk_000002",
        "chunk_000004",
    ]
    assert rec.events == ref_rec.events
    assert _bits(result.carry) == _bits(ref.carry)
    assert not result.stopped_by_request


def test_cadence_every_chunk_by_default(tmp_path):
    result, _ = _run(tmp_path, 3)
    assert result.saved == (0, 1, 2)


def test_a_crash_between_saves_resumes_from_the_older_one(reference, tmp_path):
    ref, ref_rec = reference
    clock = FakeClock(10.0)

    def crash_at_3(chunk, carry, metrics):
        if chunk == 3:
            raise RuntimeError("killed")

    with pytest.raises(RuntimeError, match="killed"):
        run_chunks(
            clock.chunk_fn,
            init_fn,
            total_chunks=5,
            ckpt_dir=tmp_path,
            config=CONFIG,
            on_chunk=crash_at_3,
            checkpoint_every_s=25.0,
            clock=clock,
        )
    rec = Recorder()
    again, _ = _run(tmp_path, 5, rec, checkpoint_every_s=25.0, clock=clock)
    # Chunk 3 died unsaved: the run rewinds to the save of chunk 2.
    assert (again.resumed_from, again.chunks_run) == (2, 2)
    assert rec.events[0] == ("rewind", 2)
    assert rec.events[1:] == ref_rec.events[3:]
    assert _bits(again.carry) == _bits(ref.carry)


def test_a_stop_request_saves_the_chunk_in_flight_and_resume_goes_on(
    reference, tmp_path
):
    ref, ref_rec = reference
    runs = []

    def request_after_1():
        return len(runs) >= 2  # e.g. a SIGTERM while chunk 1 was in flight

    def counting(carry):
        runs.append(1)
        return chunk_fn(carry)

    first = run_chunks(
        counting,
        init_fn,
        total_chunks=5,
        ckpt_dir=tmp_path,
        config=CONFIG,
        checkpoint_every_s=3600.0,
        stop_requested=request_after_1,
    )
    assert first.stopped_by_request and first.saved == (1,)
    assert first.chunks_run == 2
    second, rec = _run(tmp_path, 5, checkpoint_every_s=3600.0)
    assert (second.resumed_from, second.chunks_run, second.saved) == (1, 3, (4,))
    assert not second.stopped_by_request
    assert rec.events[1:] == ref_rec.events[2:]
    assert _bits(second.carry) == _bits(ref.carry)


def test_a_request_at_the_last_chunk_is_a_finished_run(tmp_path):
    result = run_chunks(
        chunk_fn,
        init_fn,
        total_chunks=2,
        ckpt_dir=tmp_path,
        config=CONFIG,
        stop_requested=lambda: True,
    )
    assert result.chunks_run == 1 and result.stopped_by_request
    result = run_chunks(
        chunk_fn,
        init_fn,
        total_chunks=2,
        ckpt_dir=tmp_path,
        config=CONFIG,
        stop_requested=lambda: True,
    )
    assert result.chunks_run == 1 and not result.stopped_by_request


@pytest.mark.parametrize("value", [-1.0, float("nan"), float("inf"), "60", True])
def test_bad_cadence_names_the_field(tmp_path, value):
    with pytest.raises(ValueError, match="checkpoint_every_s"):
        run_chunks(
            chunk_fn,
            init_fn,
            total_chunks=2,
            ckpt_dir=tmp_path,
            config=CONFIG,
            checkpoint_every_s=value,
        )


def test_stop_on_signal_takes_the_first_signal_and_restores_the_handlers():
    before = signal.getsignal(signal.SIGTERM), signal.getsignal(signal.SIGINT)
    with StopOnSignal() as stop:
        assert signal.getsignal(signal.SIGINT) == stop._handle
        assert not stop()
        signal.raise_signal(signal.SIGINT)
        assert stop() and stop.signum == signal.SIGINT
        # The previous handlers are back: a second signal acts as before.
        assert (
            signal.getsignal(signal.SIGTERM),
            signal.getsignal(signal.SIGINT),
        ) == before
        with pytest.raises(KeyboardInterrupt):
            signal.raise_signal(signal.SIGINT)
    assert (signal.getsignal(signal.SIGTERM), signal.getsignal(signal.SIGINT)) == before
