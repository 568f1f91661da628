"""run_chunks in-process: resume equals an uninterrupted run; refusals."""

import shutil

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from acerjax.experiment import CheckpointError, run_chunks
from acerjax.experiment import checkpoint as ckpt_module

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
