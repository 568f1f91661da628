"""experiments/gpu_kernels.py: the deviceless kernel counts' plumbing, on the CPU.

CI has no CUDA plugin, so the script is run with ``--target cpu``: the same
lowering of the benchmark's scans at abstract shapes placed on a device, and
the same counting, as for the H100 target.
"""

import json
import pathlib
import sys

import jax
import pytest

EXPERIMENTS = pathlib.Path(__file__).resolve().parents[1] / "experiments"


@pytest.fixture(scope="module")
def gpu_kernels():
    sys.path.insert(0, str(EXPERIMENTS))
    try:
        import gpu_kernels

        yield gpu_kernels
    finally:
        sys.path.remove(str(EXPERIMENTS))


def test_counts_each_build_and_the_floor_once(gpu_kernels, tmp_path):
    from bench_replay import Variant

    device = gpu_kernels.target_device("cpu")
    variants = [Variant.parse("flat/explicit"), Variant.parse("flat/explicit/reduce")]
    rows = gpu_kernels.count_builds(
        "octopus", variants, [1], device, steps=2, dump=tmp_path
    )
    assert [r["variant"] for r in rows] == [
        "flat/explicit",
        "floor",
        "flat/explicit/reduce",
    ]
    for r in rows:
        assert r["kernels"] == sum(r["counts"].values()) > 0
        listing = tmp_path / f"{r['variant'].replace('/', '_')}_1.kernels.txt"
        assert len(listing.read_text().splitlines()) == r["kernels"]
    # A replay step does more than the bare two-gradient update.
    assert rows[0]["kernels"] > rows[1]["kernels"]
    json.dumps(rows)  # what --json writes


def test_shapes_are_placed_without_copying(gpu_kernels):
    device = jax.devices("cpu")[0]
    tree = {"a": jax.numpy.ones((2, 3)), "k": jax.random.split(jax.random.key(0), 4)}
    shapes = gpu_kernels.on_device(tree, device)
    assert shapes["a"].shape == (2, 3) and shapes["a"].sharding.device_set == {device}
    assert shapes["k"].shape == (4,) and shapes["k"].dtype == tree["k"].dtype
