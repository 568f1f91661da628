"""The sweep's memory estimate, and its refusal before anything compiles."""

import pathlib
import sys

import jax
import pytest

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "acer"))
from acer_toy_setup import toy_config  # noqa: E402

from acerjax.experiment import memory  # noqa: E402
from acerjax.experiment.sweep import SweepSpec, announce, build_batch  # noqa: E402


def _spec(seeds=3):
    return SweepSpec(
        name="toy",
        config=toy_config(True, comp_steps=2, max_episodes=40),
        constants=(1e-2,),
        seeds=seeds,
        episodes=4,
        env_steps=200,
        chunk_steps=100,
    )


@pytest.fixture(scope="module")
def batch():
    return build_batch(_spec(), None)


def test_the_estimate_is_the_bytes_of_an_initialised_learner(batch):
    # Reference: the leaves of a state the learner really builds.
    row = jax.tree.map(lambda x: x[0], batch.hparams)
    state = batch.learner.init(batch.keys[0], row)
    nbytes = sum(x.nbytes for x in jax.tree.leaves(state))  # keys: 8 bytes each
    state_bytes, database_bytes = memory.learner_bytes(
        batch.learner, batch.hparams, batch.keys
    )
    assert state_bytes == nbytes
    assert database_bytes == sum(x.nbytes for x in jax.tree.leaves(state.buffer))
    # The toy's database: 1000 rows of float32.
    assert database_bytes >= 1000 * 4 * state.buffer.data.shape[-1]


def test_a_cpu_sweep_is_measured_against_the_host_ram(batch):
    e = memory.estimate(batch.learner, batch.hparams, batch.keys, batch.mesh)
    assert e.learners == batch.num_padded == 6  # 2 settings × 3 seeds
    assert e.where == "host RAM" and e.available > 2**20
    assert e.needed == 6 * e.state_bytes and e.fits


def test_too_large_is_one_line_with_both_numbers_and_the_flag():
    e = memory.MemoryEstimate(
        learners=40_000,
        state_bytes=1_270_000,
        database_bytes=1_200_000,
        available=25_300_000_000,
        where="host RAM",
    )
    assert not e.fits
    with pytest.raises(memory.SweepTooLarge) as info:
        memory.check_fits(e)
    message = str(info.value)
    assert "\n" not in message
    assert "50.8 GB" in message and "25.3 GB of host RAM" in message
    assert "--seeds" in message and "40000 learners" in message


def test_the_sweep_is_refused_before_compiling(batch, monkeypatch, tmp_path, capsys):
    # A device of 1 kB: the refusal comes from shapes, before any jit runs.
    from acerjax.experiment.cli import SweepScript

    monkeypatch.setattr(memory, "device_memory", lambda device: (1000, "a tiny RAM"))
    compiled = []
    monkeypatch.setattr(
        "acerjax.experiment.sweep.compile_programs",
        lambda *a: compiled.append(a) or pytest.fail("compiled"),
    )
    script = SweepScript(
        name="toy",
        description="toy",
        sizes={"small": {}},
        add_flags=lambda p: None,
        build_spec=lambda args, size: _spec(),
    )
    with pytest.raises(SystemExit) as info:
        script.main(["--out", str(tmp_path / "run")])
    assert info.value.code == 2 and not compiled
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "1 kB of a tiny RAM" in err and "--seeds" in err
    assert not (tmp_path / "run").exists()


def test_the_sweep_says_what_it_builds_before_compiling(batch):
    import io

    out = io.StringIO()
    announce(_spec(), batch, file=out)
    (line,) = out.getvalue().splitlines()
    assert line.startswith("toy: 6 learners (2 settings × 3 seeds) on cpu, state ")
    assert "host RAM; compiling the 100-step chunk first" in line
