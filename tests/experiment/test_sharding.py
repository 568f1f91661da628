"""Learner-axis sharding: pad/unpad/shard, and a sweep's device-count invariance."""

import csv
import doctest
import json
import os
import pathlib
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from acerjax.experiment import run_chunks, sharding
from acerjax.experiment.sharding import (
    learner_mesh,
    maybe_initialize_distributed,
    pad_learners,
    shard_learners,
    unpad,
)

REPO = pathlib.Path(__file__).resolve().parents[2]
HERE = pathlib.Path(__file__).resolve().parent


def _tree(n):
    return {
        "key": jax.random.split(jax.random.key(3), n),
        "x": jnp.arange(n * 2, dtype=jnp.float32).reshape(n, 2),
        "flag": jnp.arange(n) % 2 == 0,
    }


def test_docstring_examples():
    result = doctest.testmod(sharding, optionflags=doctest.ELLIPSIS)
    assert result.attempted > 0 and result.failed == 0


def test_pad_repeats_the_last_learner_keys_included():
    tree = _tree(5)
    padded, real = pad_learners(tree, 4)
    assert real == 5
    assert padded["x"].shape == (8, 2) and padded["key"].shape == (8,)
    data = jax.random.key_data(padded["key"])
    for i in range(5, 8):
        np.testing.assert_array_equal(padded["x"][i], tree["x"][4])
        np.testing.assert_array_equal(data[i], jax.random.key_data(tree["key"])[4])
    back = unpad(padded, real)
    np.testing.assert_array_equal(back["x"], tree["x"])
    np.testing.assert_array_equal(
        jax.random.key_data(back["key"]), jax.random.key_data(tree["key"])
    )


def test_pad_is_a_no_op_when_the_count_divides():
    tree = _tree(6)
    padded, real = pad_learners(tree, 3)
    assert padded is tree and real == 6


@pytest.mark.parametrize(
    "tree, multiple",
    [
        ({"a": jnp.zeros(3), "b": jnp.zeros(4)}, 2),  # leading axes disagree
        ({"a": jnp.zeros(())}, 2),  # no learner axis
        ({"a": jnp.zeros(3)}, 0),
    ],
)
def test_pad_refuses_bad_input(tree, multiple):
    with pytest.raises(ValueError):
        pad_learners(tree, multiple)


def test_shard_learners_on_one_device_keeps_values_and_keys():
    mesh = learner_mesh()
    tree = _tree(3)
    out = shard_learners(tree, mesh)
    for leaf in jax.tree.leaves(out):
        assert leaf.sharding.spec == jax.sharding.PartitionSpec("learners")
    assert out["key"].dtype == tree["key"].dtype
    np.testing.assert_array_equal(
        jax.random.key_data(out["key"]), jax.random.key_data(tree["key"])
    )
    np.testing.assert_array_equal(out["x"], tree["x"])


def _subprocess(args, **kw):
    env = dict(os.environ)
    env.setdefault("ACERJAX_JAX_CACHE", str(REPO / ".jax_cache"))
    env.pop("XLA_FLAGS", None)  # the child sets its own device count
    return subprocess.run(
        [sys.executable, *args],
        capture_output=True,
        text=True,
        cwd=REPO,
        env=env,
        timeout=300,
        **kw,
    )


# Four simulated devices, no learner: the layout itself, and that a donated
# jit with fixed shardings keeps the carry split call after call.
_FOUR_DEVICE_CHECK = textwrap.dedent(
    """
    import os
    os.environ["XLA_FLAGS"] = "--xla_force_host_platform_device_count=4"
    import jax, jax.numpy as jnp, numpy as np
    from acerjax.experiment.sharding import (
        learner_mesh, learner_sharding, pad_learners, shard_learners)
    mesh = learner_mesh()
    assert mesh.size == 4
    tree = {"key": jax.random.split(jax.random.key(0), 5), "x": jnp.arange(5.0)}
    padded, real = pad_learners(tree, mesh.size)
    out = shard_learners(padded, mesh)
    rows = sorted(
        (s.device.id, s.index[0].start, s.index[0].stop)
        for s in out["x"].addressable_shards)
    assert rows == [(0, 0, 2), (1, 2, 4), (2, 4, 6), (3, 6, 8)], rows
    assert len(out["key"].addressable_shards) == 4
    try:
        shard_learners(tree, mesh)
    except ValueError:
        pass
    else:
        raise AssertionError("5 learners on 4 devices must be refused")
    s = learner_sharding(mesh)
    step = jax.jit(
        lambda c: {"key": jax.vmap(lambda k: jax.random.split(k)[0])(c["key"]),
                   "x": c["x"] * 2},
        in_shardings=s, out_shardings=s, donate_argnums=0)
    # A carry on one device (as a restore without sharding= gives) placed
    # again by shard_learners gets the layout the donated jit keeps.
    carry = shard_learners(jax.device_put(jax.device_get(out)), mesh)
    for _ in range(3):
        carry = step(carry)
    assert carry["x"].sharding == s and carry["key"].sharding == s
    assert np.asarray(carry["x"])[:real].tolist() == [0.0, 8.0, 16.0, 24.0, 32.0]
    print("ok")
    """
)


def test_four_device_layout():
    proc = _subprocess(["-c", _FOUR_DEVICE_CHECK])
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.strip().endswith("ok")


def test_place_hook_runs_on_fresh_and_restored_carries(tmp_path):
    placed = []

    def place(carry):
        placed.append(float(carry))
        return carry

    def run(total):
        return run_chunks(
            jax.jit(lambda c: (c + 1, {"train/c": c + 1})),
            lambda: jnp.zeros(()),
            total_chunks=total,
            ckpt_dir=tmp_path,
            config={"toy": 1},
            place=place,
        )

    assert float(run(2).carry) == 2.0
    assert float(run(4).carry) == 4.0  # resumes from chunk 1's checkpoint
    assert placed == [0.0, 2.0]


# --- multi-host: the decision logic only (no second host here) -------------


@pytest.fixture
def init_calls(monkeypatch):
    calls = []
    monkeypatch.setattr(jax.distributed, "is_initialized", lambda: False)
    monkeypatch.setattr(jax.distributed, "initialize", lambda **kw: calls.append(kw))
    return calls


@pytest.mark.parametrize(
    "environ, expected",
    [
        ({}, None),
        ({"SLURM_NTASKS": "1"}, None),
        ({"SLURM_NTASKS": "4"}, {}),
        ({"OMPI_COMM_WORLD_SIZE": "2"}, {}),
        (
            {
                "JAX_COORDINATOR_ADDRESS": "10.0.0.1:1234",
                "JAX_NUM_PROCESSES": "2",
                "JAX_PROCESS_ID": "1",
            },
            {
                "coordinator_address": "10.0.0.1:1234",
                "num_processes": 2,
                "process_id": 1,
            },
        ),
    ],
)
def test_maybe_initialize_distributed(init_calls, environ, expected):
    called = maybe_initialize_distributed(environ)
    assert called == (expected is not None)
    assert init_calls == ([] if expected is None else [expected])


# --- the sweep on 1 and on 4 devices ---------------------------------------


@pytest.fixture(scope="module")
def sweeps(tmp_path_factory):
    runs = {}
    for devices, flags in ((1, []), (4, ["--resume-at-chunk", "1"])):
        out = tmp_path_factory.mktemp(f"devices{devices}")
        proc = _subprocess(
            [
                str(HERE / "sharded_sweep_run.py"),
                "--devices",
                str(devices),
                "--out",
                str(out),
                *flags,
            ]
        )
        assert proc.returncode == 0, proc.stderr[-3000:]
        runs[devices] = {
            "line": json.loads(proc.stdout.strip().splitlines()[-1]),
            "rows": list(csv.DictReader((out / "toy_curves.csv").open())),
            "summary": json.loads((out / "toy_summary.json").read_text()),
            "metrics": dict(np.load(out / "final.npz")),
        }
    return runs


def test_sweep_layout_and_padding(sweeps):
    one, four = sweeps[1], sweeps[4]
    assert one["line"] == {
        "devices": 1,
        "learners": 6,
        "resumed_from": None,
        "device_count": 1,
        "padded_learners": 0,
    }
    # 6 learners pad to 8 on 4 devices; the 4-device run resumed from chunk 0
    # (its carry restored straight into the learner sharding, which
    # run_sweep passes to run_chunks as sharding=).
    assert four["line"] == {
        "devices": 4,
        "learners": 6,
        "resumed_from": 0,
        "device_count": 4,
        "padded_learners": 2,
    }
    for run in (one, four):
        assert all(v.shape[0] == 6 for v in run["metrics"].values())
        # 6 learners × 5 episodes: the padded copies logged nothing.
        assert len(run["rows"]) == 30
        assert run["summary"]["learners"] == 6
        # The stop condition (every real learner has 5 episodes) ended it early.
        assert run["summary"]["env_steps_per_learner"] == 600


# Step-sizes are bit-identical across device counts only for a given CPU's code
# generation. The per-episode geometric means of β, exp(Σ ln β / n), and the
# current β are computed on [learners-per-device] vectors, and XLA:CPU
# vectorizes those elementwise loops differently for different vector lengths
# and instruction sets (jnp.log of the same floats in arrays of 3 and of 1
# differs in the last bit for ~15 % of values; no XLA flag changes it). So with
# 6 learners on one device and 2 on each of four, the step-size columns and
# metrics (episode/… and train/…) may differ by a few ulps: they are compared
# with STEP_SIZE_RTOL, about 8 float32 ulps. Everything else, the learning
# itself included (returns, lengths, successes), must be bit-identical.
_ULP_COLUMNS = ("actor_step_size", "critic_step_size")
STEP_SIZE_RTOL = 1e-6


def _is_step_size(name: str) -> bool:
    """``episode/actor_step_size``, ``train/critic_step_size``, a CSV column …"""
    return name.rsplit("/", 1)[-1] in _ULP_COLUMNS


def test_step_size_metrics_are_recognised():
    # The comparison below must catch the metrics of both groups.
    for name in (
        "episode/actor_step_size",
        "train/actor_step_size",
        "train/critic_step_size",
        "critic_step_size",
    ):
        assert _is_step_size(name), name
    assert not _is_step_size("train/actor_halvings")
    assert not _is_step_size("episode/return")


def test_per_learner_results_do_not_depend_on_the_device_count(sweeps):
    one, four = sweeps[1], sweeps[4]
    assert len(one["rows"]) == len(four["rows"])
    for a, b in zip(one["rows"], four["rows"], strict=True):
        exact = {k: v for k, v in a.items() if not _is_step_size(k)}
        assert exact == {k: b[k] for k in exact}
        for k in _ULP_COLUMNS:
            np.testing.assert_allclose(
                float(a[k]), float(b[k]), rtol=STEP_SIZE_RTOL, err_msg=k
            )
    assert {n for n in one["metrics"] if _is_step_size(n)} == {
        f"{group}/{column}" for group in ("episode", "train") for column in _ULP_COLUMNS
    }
    for name, value in one["metrics"].items():
        if _is_step_size(name):
            np.testing.assert_allclose(
                value, four["metrics"][name], rtol=STEP_SIZE_RTOL, err_msg=name
            )
        else:
            np.testing.assert_array_equal(value, four["metrics"][name], err_msg=name)
    for field in ("settings", "learners", "episodes_min", "faulted_learners"):
        assert one["summary"][field] == four["summary"][field]
