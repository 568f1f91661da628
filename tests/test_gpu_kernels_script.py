"""experiments/gpu_kernels.py and hlo_kernels.py: deviceless compilation plumbing.

CI has no CUDA plugin, so the script compiles for ``--target cpu``: the same
lowering of the benchmark's scans at abstract shapes placed on a device, and
the same reading of the compiled HLO. No test asserts a compiler's number of
kernels: only that the listing and the counts describe the same body.
"""

import json
import pathlib
import sys

import jax
import jax.numpy as jnp
import pytest

EXPERIMENTS = pathlib.Path(__file__).resolve().parents[1] / "experiments"


@pytest.fixture(scope="module")
def scripts():
    sys.path.insert(0, str(EXPERIMENTS))
    try:
        import gpu_kernels
        import hlo_kernels

        yield gpu_kernels, hlo_kernels
    finally:
        sys.path.remove(str(EXPERIMENTS))


def test_replay_and_floor_compile_for_a_device_and_are_listed(scripts, tmp_path):
    gpu_kernels, _ = scripts
    device = gpu_kernels.target_device("cpu")
    rows = gpu_kernels.count_kernels("octopus", [1], device, steps=2, dump=tmp_path)
    assert [r["program"] for r in rows] == ["replay", "floor"]
    for r in rows:
        assert r["kernels"] == sum(r["counts"].values()) > 0
        listing = tmp_path / f"{r['program']}_1.kernels.txt"
        assert len(listing.read_text().splitlines()) == r["kernels"]
    json.dumps(rows)  # what --json writes


def test_shapes_are_placed_without_copying(scripts):
    gpu_kernels, _ = scripts
    device = jax.devices("cpu")[0]
    tree = {"a": jnp.ones((2, 3)), "k": jax.random.split(jax.random.key(0), 4)}
    shapes = gpu_kernels.on_device(tree, device)
    assert shapes["a"].shape == (2, 3) and shapes["a"].sharding.device_set == {device}
    assert shapes["k"].shape == (4,) and shapes["k"].dtype == tree["k"].dtype


def test_listing_agrees_with_counts(scripts, tmp_path, capsys):
    _, hlo_kernels = scripts

    def f(x):
        body = lambda c, _: (jnp.tanh(c @ c.T) * 2 + jnp.sum(c), None)  # noqa: E731
        return jax.lax.scan(body, x, None, 4)[0]

    text = jax.jit(f).lower(jnp.ones((3, 3))).compile().as_text()
    counts = hlo_kernels.loop_body_kernels(text)
    listing = hlo_kernels.loop_body_listing(text)
    assert len(listing) == sum(counts.values()) >= 1
    assert {op for op, _, _ in listing} == set(counts)
    path = tmp_path / "f.hlo.txt"
    path.write_text(text)
    hlo_kernels.main([str(path)])
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith(f"# {path}: total={len(listing)}")
    assert len(out) == len(listing) + 1
    no_loop = jax.jit(jnp.sin).lower(jnp.ones(3)).compile().as_text()
    assert hlo_kernels.loop_body_listing(no_loop) == []
